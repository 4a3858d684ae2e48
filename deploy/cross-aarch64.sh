#!/usr/bin/env bash
# Cross-builds swathclean, fake-sonar, tile-tap and the Kongsberg driver swathclean-kongsberg for
# aarch64-unknown-linux-gnu and runs the demo pipeline on the first three under qemu-user
# (deploy/README.md, "aarch64"); the driver is only checked to start (`--check` of its shipped
# config under qemu), since the pipeline's sonar here is fake-sonar.
#
#   deploy/cross-aarch64.sh [--pings N] [--iteration-cap N] [--profile release|vehicle]
#                           [--build-only]
#
# Needs the rustup target aarch64-unknown-linux-gnu and Debian's gcc-aarch64-linux-gnu,
# libc6-dev-arm64-cross and qemu-user. The linker is set for this invocation only
# (`cargo --config`), so x86 builds are untouched; the cross build has its own target
# directory, target/aarch64, so it never waits on the lock of target/release.
#
# The run: without binfmt_misc (as in a container) the host kernel cannot exec an aarch64
# binary, so `swathclean demo`, which starts its three processes itself, cannot start them
# under qemu. The script therefore starts the same three processes as the demo, each under
# qemu-aarch64, with their own iceoryx2 prefix and root path (as the README's "by hand"
# section does), and checks what the demo checks: every published ping in a tile, tile-tap and
# fake-sonar exit 0, and the service exits 0 on SIGTERM. It exits non-zero otherwise.
# The solver is many times slower under qemu-user than native, so by default the service runs
# with `workers.iteration-cap = 20` (the shipped config's only other change besides the prefix
# and the iceoryx2 file); `--iteration-cap 0` keeps the core's own cap of 200.
set -euo pipefail
cd "$(dirname "$0")/.."

target=aarch64-unknown-linux-gnu
pings=300
iteration_cap=20
profile=release
build_only=0
while [[ $# -gt 0 ]]; do
    case $1 in
    --pings) pings=$2; shift 2 ;;
    --iteration-cap) iteration_cap=$2; shift 2 ;;
    --profile) profile=$2; shift 2 ;;
    --build-only) build_only=1; shift ;;
    -h | --help) sed -n '2,22p' "$0"; exit 0 ;;
    *) echo "cross-aarch64: unknown argument $1" >&2; exit 2 ;;
    esac
done

# Zero pings would pass every check below without running anything.
if ! [[ $pings =~ ^[1-9][0-9]*$ ]]; then
    echo "cross-aarch64: --pings must be a positive number, not $pings" >&2
    exit 2
fi
if ! [[ $iteration_cap =~ ^[0-9]+$ ]]; then
    echo "cross-aarch64: --iteration-cap must be a number, not $iteration_cap" >&2
    exit 2
fi

missing=()
for tool in aarch64-linux-gnu-gcc qemu-aarch64; do
    command -v "$tool" >/dev/null || missing+=("$tool")
done
if [[ ! -e /usr/aarch64-linux-gnu/lib/ld-linux-aarch64.so.1 ]]; then
    missing+=(/usr/aarch64-linux-gnu/lib/ld-linux-aarch64.so.1)
fi
if [[ ${#missing[@]} -gt 0 ]]; then
    echo "cross-aarch64: missing ${missing[*]}" >&2
    echo "  apt-get install gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user" >&2
    exit 1
fi
rustup target add "$target"

target_dir=target/aarch64
bin_dir=$target_dir/$target/$profile
echo "== cross build ($profile) into $bin_dir"
t0=$SECONDS
cargo build --profile "$profile" --target "$target" --target-dir "$target_dir" \
    --config "target.$target.linker=\"aarch64-linux-gnu-gcc\"" \
    -p service -p swathclean-tools -p swathclean-kongsberg \
    --bin swathclean --bin fake-sonar --bin tile-tap --bin swathclean-kongsberg
build_s=$((SECONDS - t0))

# An ELF for the wrong machine would run natively and prove nothing: check e_machine (0xB7).
for bin in swathclean fake-sonar tile-tap swathclean-kongsberg; do
    machine=$(od -An -t x2 -j 18 -N 2 "$bin_dir/$bin" | tr -d ' ')
    if [[ $machine != 00b7 ]]; then
        echo "cross-aarch64: $bin_dir/$bin is not an aarch64 ELF (e_machine 0x$machine)" >&2
        exit 1
    fi
done
echo "cross build: ${build_s} s; swathclean, fake-sonar, tile-tap, swathclean-kongsberg are aarch64 ELF files"
if [[ $build_only -eq 1 ]]; then
    exit 0
fi

qemu=(qemu-aarch64 -L /usr/aarch64-linux-gnu)
echo "== qemu-user run: $("${qemu[@]}" "$bin_dir/swathclean" --version) under $("${qemu[@]}" --version | head -n 1)"
# The driver starts and reads its shipped config (it needs a processing unit to do more).
"${qemu[@]}" "$bin_dir/swathclean-kongsberg" --config deploy/config/kongsberg.toml --check >/dev/null
echo "swathclean-kongsberg --check of deploy/config/kongsberg.toml: ok under qemu"

out=target/aarch64/demo
rm -rf "$out"
mkdir -p "$out"
prefix="xa64$$"
# The pipeline's own iceoryx2 root path, so that it never meets another pipeline's files.
root=$(mktemp -d "/tmp/swathclean-$prefix.XXXXXX")
sed "s|^root-path = .*|root-path = \"$root/\"|" deploy/config/iceoryx2.toml >"$out/iceoryx2.toml"
sed -e "s|^prefix = .*|prefix = \"$prefix\"|" \
    -e "s|^iceoryx2-config = .*|iceoryx2-config = \"iceoryx2.toml\"|" \
    -e "s|^iteration-cap = .*|iteration-cap = $iteration_cap|" \
    deploy/config/service.toml >"$out/service.toml"
for key in "prefix = \"$prefix\"" "iteration-cap = $iteration_cap"; do
    grep -qx "$key" "$out/service.toml" || { echo "cross-aarch64: could not set $key" >&2; exit 1; }
done

pids=()
cleanup() {
    for pid in "${pids[@]}"; do
        kill -TERM "$pid" 2>/dev/null || true
    done
    for pid in "${pids[@]}"; do
        wait "$pid" 2>/dev/null || true
    done
    rm -rf "$root"
    rm -f /dev/shm/"${prefix}"_* 2>/dev/null || true
}
trap cleanup EXIT

t0=$SECONDS
"${qemu[@]}" "$bin_dir/swathclean" serve --config "$out/service.toml" --check
MALLOC_ARENA_MAX=1 "${qemu[@]}" "$bin_dir/swathclean" serve --config "$out/service.toml" >"$out/serve.log" 2>&1 &
serve_pid=$!
pids+=("$serve_pid")
"${qemu[@]}" "$bin_dir/tile-tap" --prefix "$prefix" --iceoryx2-config "$out/iceoryx2.toml" \
    --expect-pings "$pings" --truth "$out/truth.json" --summary "$out/tile-tap-summary.json" \
    --idle-timeout-s 600 --timeout-s 1800 >"$out/tile-tap.out" 2>"$out/tile-tap.log" &
tap_pid=$!
pids+=("$tap_pid")
"${qemu[@]}" "$bin_dir/fake-sonar" --prefix "$prefix" --iceoryx2-config "$out/iceoryx2.toml" \
    --pings "$pings" --rate max --wait-service --wait-tile-subscribers 1 --wait-timeout-s 600 \
    --truth "$out/truth.json" >"$out/fake-sonar.out" 2>"$out/fake-sonar.log" &
sonar_pid=$!
pids+=("$sonar_pid")

failed=0
if ! wait "$sonar_pid"; then
    echo "cross-aarch64: fake-sonar failed, see $out/fake-sonar.log" >&2
    failed=1
    kill -TERM "$tap_pid" 2>/dev/null || true
fi
wait "$tap_pid" || { echo "cross-aarch64: tile-tap failed, see $out/tile-tap.log" >&2; failed=1; }
# As systemd stops it: the service must finish, flush and exit 0.
kill -TERM "$serve_pid"
serve_status=0
wait "$serve_pid" || serve_status=$?
pids=()
run_s=$((SECONDS - t0))
if [[ $serve_status -ne 0 ]]; then
    echo "cross-aarch64: the service exited $serve_status on SIGTERM, see $out/serve.log" >&2
    failed=1
fi
cat "$out/fake-sonar.out" "$out/tile-tap.out"

# The demo's accounting, from tile-tap's summary (pretty JSON, one key a line).
count() { sed -n "s/^ *\"$1\": *\([0-9][0-9]*\).*/\1/p" "$out/tile-tap-summary.json"; }
published=$(count pings_published)
received=$(count pings_received)
in_tiles=$(count pings_in_tiles)
tiles=$(count tiles)
missed=$(count tiles_missed)
echo "qemu run: ${run_s} s; $pings pings asked, ${published:-?} published, ${received:-?} received, ${in_tiles:-?} in ${tiles:-?} tiles, ${missed:-?} tiles missed"
if [[ $failed -ne 0 || $published != "$pings" || $received != "$pings" || $in_tiles != "$pings" ||
    $missed != 0 || ${tiles:-0} -lt 1 ]]; then
    echo "cross-aarch64: FAILED (not every ping in a tile, or a process failed; logs in $out)" >&2
    exit 1
fi
echo "cross-aarch64: ok, every ping in a tile on aarch64 (cross build ${build_s} s, qemu run ${run_s} s)"
