#!/usr/bin/env bash
# The reliability probe of issue 26 at the behaviour level: one small reproduction per class of
# defect, run on the binaries of a directory (swathclean, fake-sonar, tile-tap), so that the
# same script shows the classes failing on binaries built before the fixes and passing after.
#
#   tests/probe/faults.sh DIR [CASE...]     e.g. tests/probe/faults.sh target/release
#
# Prints a PASS/FAIL table and exits non-zero if any case fails. Each case runs under its own
# iceoryx2 prefix and scratch directory, and every process it starts is killed by its id and
# its prefix's files removed at the end. Waits poll for a condition with a generous deadline;
# the one fixed wait is the window in which a stopped and continued process must not exit.
set -u

if [ $# -lt 1 ] || [ ! -x "$1/swathclean" ]; then
    echo "usage: $0 DIR [CASE...]  (DIR holds swathclean, fake-sonar and tile-tap)" >&2
    exit 2
fi
command -v jq >/dev/null || { echo "$0: needs jq (to read tile-tap's summary)" >&2; exit 2; }
BIN=$(cd "$1" && pwd)
shift
SC=$BIN/swathclean
SONAR=$BIN/fake-sonar
TAP=$BIN/tile-tap
WORK=$(mktemp -d "${TMPDIR:-/tmp}/swathclean-probe.XXXXXX")
PIDS=()
PREFIXES=()
RESULTS=()
FAILED=0

# The process is a live child of this script (a pid reused by another process after ours
# was reaped is not).
ours() {
    [ "$(awk '{print $4}' "/proc/$1/stat" 2>/dev/null)" = "$$" ] && ! gone "$1"
}

cleanup() {
    for pid in "${PIDS[@]}"; do
        ours "$pid" && kill -KILL "$pid" 2>/dev/null
    done
    for pid in "${PIDS[@]}"; do
        wait "$pid" 2>/dev/null
    done
    for p in "${PREFIXES[@]}"; do
        rm -rf /dev/shm/"${p}"_* /tmp/iceoryx2/"${p}"_* /tmp/iceoryx2/services/"${p}"_* \
            /tmp/iceoryx2/nodes/"${p}"_*
    done
    if [ "$FAILED" -eq 0 ]; then
        rm -rf "$WORK"
    else
        echo "logs kept in $WORK" >&2
    fi
}
trap cleanup EXIT

# start NAME CMD...: runs CMD in the background, output in $D/NAME.log; its pid in $LAST.
start() {
    local name=$1
    shift
    RUST_LOG=info "$@" >"$D/$name.log" 2>&1 &
    LAST=$!
    PIDS+=("$LAST")
}

# until_true SECONDS CMD...: polls CMD every 0.1 s until it succeeds (0) or the time is up (1).
until_true() {
    local end=$((SECONDS + $1))
    shift
    until "$@"; do
        [ "$SECONDS" -ge "$end" ] && return 1
        sleep 0.1
    done
}

# The process has exited (gone, or a zombie not yet reaped).
gone() { [ ! -e "/proc/$1" ] || [ "$(awk '{print $3}' "/proc/$1/stat" 2>/dev/null)" = Z ]; }
any_gone() {
    local pid
    for pid in "$@"; do gone "$pid" && return 0; done
    return 1
}
stopped() { [ "$(awk '{print $3}' "/proc/$1/stat" 2>/dev/null)" = T ]; }
logged() { grep -q -- "$2" "$D/$1.log" 2>/dev/null; }

# finish PID SECONDS: waits for PID to exit; its exit status in $RC (124 if it did not).
finish() {
    if until_true "$2" gone "$1"; then
        wait "$1" 2>/dev/null
        RC=$?
    else
        RC=124
    fi
}

# stop_continue PID: SIGSTOP, until the kernel shows it stopped, then SIGCONT.
stop_continue() {
    kill -STOP "$1" && until_true 30 stopped "$1" && kill -CONT "$1"
}

# A service config for the case's prefix, with $1 added to its [ipc] table; the state file
# only where the binary knows it.
service_config() {
    local ipc_extra=${1:-}
    local state=""
    printf '[state]\nfile = "%s"\n' "$D/serve-state.json" >"$D/state.toml"
    if "$SC" serve --check --config "$D/state.toml" >/dev/null 2>&1; then
        state=$(cat "$D/state.toml")
    fi
    printf '[ipc]\nprefix = "%s"\n%s\n[swath]\nblock-pings = 48\noverlap-pings = 8\n[timing]\nsonar-silence-ms = 1000\nhousekeeping-ms = 200\n%s\n' \
        "$P" "$ipc_extra" "$state" >"$D/service.toml"
}

# A small swath as CSV: 64 pings of 32 beams over a flat seafloor 30 m deep.
swath_csv() {
    awk 'BEGIN { print "ping,beam,x,y,z";
        for (p = 0; p < 64; p++) for (b = 0; b < 32; b++)
            printf "%d,%d,%.2f,%.2f,%.2f\n", p, b, (b - 15.5) * 2, p * 0.5, -30 + 0.01 * ((p * 7 + b * 3) % 5) }'
}

serve_up() {
    start "$1" "$SC" serve --config "$D/service.toml"
    SERVICE=$LAST
    until_true 60 logged "$1" serving
}

case_1() {
    NOTE="serve, record and tile-tap stopped and continued"
    service_config
    serve_up serve || { NOTE="the service did not start"; return 1; }
    start record "$SC" record --prefix "$P" --out "$D/log.bin"
    local record=$LAST
    start tap "$TAP" --prefix "$P" --quiet --idle-timeout-s 600
    local tap=$LAST
    until_true 60 logged record recording || { NOTE="the recorder did not start"; return 1; }
    # Ready when the service takes frames and the tile-tap has subscribed to tiles.
    "$SONAR" --prefix "$P" --pings 1 --rate 100 --wait-tile-subscribers 1 --wait-timeout-s 60 \
        >"$D/ready.log" 2>&1 || { NOTE="the tile-tap did not subscribe"; return 1; }
    # One at a time, the tile-tap first: it ends by itself when the service publishes its final
    # status. An interrupted wait ends a process at once; three seconds is far beyond that.
    local name pid ended=""
    for name in tile-tap record serve; do
        case $name in tile-tap) pid=$tap ;; record) pid=$record ;; serve) pid=$SERVICE ;; esac
        if gone "$pid"; then
            ended="$ended $name (before its stop)"
            continue
        fi
        stop_continue "$pid" || { NOTE="could not stop and continue $name"; return 1; }
        until_true 3 gone "$pid" && ended="$ended $name"
    done
    if [ -n "$ended" ]; then
        NOTE="ended after SIGSTOP and SIGCONT:$ended"
        return 1
    fi
    # The tile-tap first: it stops by itself at the service's final status.
    for pid in "$tap" "$record" "$SERVICE"; do
        kill -TERM "$pid"
        finish "$pid" 60
        [ "$RC" -eq 0 ] || { NOTE="exit $RC after SIGTERM"; return 1; }
    done
    NOTE="all three ran on after SIGCONT, exit 0 on SIGTERM"
}

case_2() {
    service_config
    serve_up serve1 || { NOTE="the service did not start"; return 1; }
    start tap "$TAP" --prefix "$P" --expect-pings 400 --idle-timeout-s 60 --timeout-s 240
    local tap=$LAST
    start sonar "$SONAR" --prefix "$P" --pings 400 --rate 40 --seed 7 --wait-service \
        --wait-tile-subscribers 1 --wait-timeout-s 60
    local sonar=$LAST
    until_true 60 logged tap '^tile ' || { NOTE="no first tile"; return 1; }
    kill -KILL "$SERVICE"
    finish "$SERVICE" 30
    serve_up serve2 || { NOTE="the restarted service did not start"; return 1; }
    finish "$sonar" 120
    [ "$RC" -eq 0 ] || { NOTE="fake-sonar exit $RC"; return 1; }
    # The last ping's tile, then the final status, which stops the tile-tap.
    until_true 60 logged tap '^tile .*pings *[0-9]*-399 '
    kill -TERM "$SERVICE"
    finish "$tap" 120
    local tap_rc=$RC
    kill -TERM "$SERVICE" 2>/dev/null
    finish "$SERVICE" 60
    # Tile numbers seen twice: the restarted service numbered its tiles from 0 again.
    local repeated
    repeated=$(awk '/^tile / {print $2}' "$D/tap.log" | sort -n | uniq -d | wc -l)
    if [ "$tap_rc" -ne 0 ] && logged tap "pings are missing" && [ "$repeated" -eq 0 ]; then
        NOTE="tile-tap exit $tap_rc: $(grep -o '[0-9]* pings are missing' "$D/tap.log" | head -1), no tile number repeated"
        return 0
    fi
    if [ "$tap_rc" -ne 0 ] && logged tap "pings are missing"; then
        NOTE="tile-tap exit $tap_rc: pings missing reported, but $repeated tile numbers repeated"
    else
        NOTE="tile-tap exit $tap_rc: $(grep -o '[0-9]* tiles missed' "$D/tap.log" | head -1), no missing pings reported, $repeated tile numbers repeated"
    fi
    return 1
}

case_3() {
    swath_csv >"$D/in.csv"
    # The control: the same input cleans with outputs of their own.
    "$SC" clean --input "$D/in.csv" --cells "$D/cells.csv" --soundings "$D/s.csv" >"$D/control.log" 2>&1 ||
        { NOTE="the control run failed"; return 1; }
    cp "$D/in.csv" "$D/in.orig"
    ln "$D/in.csv" "$D/out.csv"
    "$SC" clean --input "$D/in.csv" --cells "$D/cells.csv" --soundings "$D/out.csv" >"$D/clean.log" 2>&1
    local rc=$?
    if [ "$rc" -ne 0 ] && cmp -s "$D/in.csv" "$D/in.orig" && logged clean "is the input"; then
        NOTE="refused (exit $rc) as the input, input unchanged"
        return 0
    fi
    NOTE="exit $rc, input $(cmp -s "$D/in.csv" "$D/in.orig" && echo unchanged || echo OVERWRITTEN)"
    return 1
}

case_4() {
    swath_csv | sed '1!s/\./,/g' >"$D/comma.csv"
    "$SC" clean --input "$D/comma.csv" --cells "$D/cells.csv" --soundings "$D/soundings.csv" >"$D/clean.log" 2>&1
    local rc=$?
    if [ "$rc" -ne 0 ] && logged clean "decimal commas"; then
        NOTE="refused (exit $rc), decimal commas named"
        return 0
    fi
    NOTE="exit $rc$(logged clean panicked && echo ' (panic)'), decimal commas not named"
    return 1
}

case_5() {
    swath_csv >"$D/in.csv"
    local n rc all=0
    NOTE=""
    for n in 18446744073709551615 1000000000; do
        "$SC" clean --input "$D/in.csv" --cells "$D/cells.csv" --soundings "$D/soundings.csv" \
            --block-pings "$n" >"$D/clean.log" 2>&1
        rc=$?
        if [ "$rc" -eq 0 ] || [ "$rc" -gt 1 ] || logged clean panicked || ! logged clean "^swathclean: --block-pings $n"; then
            NOTE="$NOTE --block-pings $n: exit $rc$(logged clean panicked && echo ' (panic)');"
            all=1
        else
            NOTE="$NOTE --block-pings $n refused naming it;"
        fi
    done
    return $all
}

case_6() {
    printf '[ipc]\nprefix = "%s"\n[swath]\nblock-pings = 4096\n[workers]\nqueue-depth = 1024\n' "$P" \
        >"$D/big.toml"
    "$SC" serve --check --config "$D/big.toml" >"$D/check.log" 2>&1
    local rc=$?
    if [ "$rc" -ne 0 ] && logged check queue-depth; then
        NOTE="serve --check refused queue-depth 1024 x block-pings 4096 (exit $rc), naming the setting"
        return 0
    fi
    NOTE="serve --check exit $rc for queue-depth 1024 x block-pings 4096"
    return 1
}

case_7() {
    mkdir -p "$D/root"
    chmod 0777 "$D/root"
    printf '[global]\nroot-path = "%s/"\n' "$D/root" >"$D/iceoryx2.toml"
    service_config "iceoryx2-config = \"$D/iceoryx2.toml\""
    start serve "$SC" serve --config "$D/service.toml"
    SERVICE=$LAST
    if until_true 20 gone "$SERVICE"; then
        finish "$SERVICE" 5
        if [ "$RC" -ne 0 ] && logged serve "is writable by"; then
            NOTE="a world-writable root path refused (exit $RC)"
            return 0
        fi
        NOTE="exit $RC without naming the writable root path"
        return 1
    fi
    NOTE="served on a world-writable root path"
    return 1
}

case_8() {
    service_config
    start record "$SC" record --prefix "$P" --out "$D/log.bin" --max-pings 96
    local record=$LAST
    until_true 60 logged record recording || { NOTE="the recorder did not start"; return 1; }
    "$SONAR" --prefix "$P" --pings 96 --rate 100 --seed 3 >"$D/sonar.log" 2>&1
    finish "$record" 60
    [ "$RC" -eq 0 ] || { NOTE="record exit $RC"; return 1; }
    serve_up serve || { NOTE="the service did not start"; return 1; }
    start tap "$TAP" --prefix "$P" --quiet --expect-pings 192 --idle-timeout-s 60 --timeout-s 240 \
        --summary "$D/summary.json"
    local tap=$LAST
    local pass rc=()
    for pass in 1 2; do
        "$SC" replay "$D/log.bin" --prefix "$P" --speed max --wait-service --wait-tile-subscribers 1 \
            >"$D/replay$pass.log" 2>&1
        rc+=($?)
    done
    if ! until_true 60 gone "$tap"; then
        kill -TERM "$SERVICE"
    fi
    finish "$tap" 60
    kill -TERM "$SERVICE" 2>/dev/null
    finish "$SERVICE" 60
    local in_tiles rejected
    in_tiles=$(jq -r '.pings_in_tiles // "none"' "$D/summary.json" 2>/dev/null)
    rejected=$(jq -r '.rejected_out_of_order // "none"' "$D/summary.json" 2>/dev/null)
    NOTE="replays exit ${rc[0]} and ${rc[1]}; ${in_tiles:-none} pings in tiles, ${rejected:-none} rejected out of order"
    if [ "${rc[1]}" -ne 0 ] || { [ "$in_tiles" = 192 ] && [ "$rejected" = 0 ]; }; then
        return 0
    fi
    return 1
}

case_9() {
    "$SC" serve --config "$D/missing.toml" 2>"$D/err.log" >/dev/null
    local rc=$?
    local esc os
    esc=$(grep -c $'\e' "$D/err.log")
    os=$(grep -o 'No such file or directory' "$D/err.log" | wc -l)
    NOTE="exit $rc, $(wc -l <"$D/err.log") lines, $esc with ESC, the OS message $os times"
    [ "$rc" -ne 0 ] && [ "$esc" -eq 0 ] && [ "$os" -eq 1 ] && [ "$(wc -l <"$D/err.log")" -eq 1 ]
}

TITLES=(
    [1]="SIGSTOP/SIGCONT ends no process"
    [2]="pings lost in a service restart are reported"
    [3]="an output hard-linked to the input is refused"
    [4]="a decimal-comma CSV is refused"
    [5]="an unbounded --block-pings is refused"
    [6]="serve --check refuses a config that cannot fit"
    [7]="a world-writable iceoryx2 root path is refused"
    [8]="a log replayed twice is cleaned or reported"
    [9]="an error is printed once, plainly"
)
CASES=("$@")
[ ${#CASES[@]} -eq 0 ] && CASES=(1 2 3 4 5 6 7 8 9)

for n in "${CASES[@]}"; do
    P="probe$$c$n"
    PREFIXES+=("$P")
    D="$WORK/case$n"
    mkdir -p "$D"
    NOTE=""
    t0=$SECONDS
    if "case_$n"; then
        verdict=PASS
    else
        verdict=FAIL
        FAILED=1
    fi
    # Whatever the case left running is stopped before the next one starts.
    for pid in "${PIDS[@]}"; do
        ours "$pid" && kill -KILL "$pid" 2>/dev/null
    done
    RESULTS+=("$(printf '| %s | %s | %s | %s s | %s |' "$n" "${TITLES[$n]}" "$verdict" "$((SECONDS - t0))" "$NOTE")")
done

echo "binaries: $BIN"
echo "| class | case | result | time | what was seen |"
echo "|---|---|---|---|---|"
printf '%s\n' "${RESULTS[@]}"
exit "$FAILED"
