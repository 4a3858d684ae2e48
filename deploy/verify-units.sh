#!/usr/bin/env bash
# Runs `systemd-analyze verify` on every unit in deploy/systemd/, against the binaries of a build
# instead of the installed /usr/local/bin ones (verify checks that each ExecStart= binary exists
# and is executable, so the shipped units fail on a machine where swathclean is not installed).
#
#   deploy/verify-units.sh [BIN_DIR]      # BIN_DIR: default target/release
#
# The units are copied into a temporary directory with `/usr/local/bin/` rewritten to BIN_DIR;
# nothing else changes. It fails if a unit still names /usr/local/bin after the rewrite, if a
# binary is missing, if systemd-analyze exits non-zero, or if it prints anything at all: an
# unknown key or a value it cannot parse is only a warning (exit 0) to systemd-analyze.
# Then the same with the drop-ins of deploy/systemd/ (*.conf) applied to every unit.
set -euo pipefail
cd "$(dirname "$0")/.."

bin_dir=$(realpath "${1:-target/release}")
units=(deploy/systemd/*.service)
if [[ ! -e ${units[0]} ]]; then
    echo "verify-units: no units in deploy/systemd/" >&2
    exit 1
fi
command -v systemd-analyze >/dev/null || {
    echo "verify-units: systemd-analyze not found (Debian package systemd)" >&2
    exit 1
}

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

for unit in "${units[@]}"; do
    copy="$work/$(basename "$unit")"
    sed "s|/usr/local/bin/|$bin_dir/|g" "$unit" >"$copy"
    if grep -q '/usr/local/bin/' "$copy"; then
        echo "verify-units: $unit still names /usr/local/bin after the rewrite" >&2
        exit 1
    fi
    # Every binary the unit runs must be there, or the check would verify nothing real: the
    # first word of each Exec*= line (systemd-analyze checks it too) and every BIN_DIR path,
    # which also catches a binary named inside a `sh -c '...'` string.
    while read -r exe; do
        if [[ ! -x $exe ]]; then
            echo "verify-units: $unit runs $exe, which is not an executable (build first)" >&2
            exit 1
        fi
    done < <(
        sed -n 's/^Exec[A-Za-z]*=[-@:+!]*\([^ ]*\).*/\1/p' "$copy"
        grep -o "$bin_dir/[A-Za-z0-9_.-]*" "$copy" || true
    )
done

# Verify all copies in one call, so that dependencies between them (fake-sonar wants
# swathclean) resolve against the copies.
out="$work/verify.out"
status=0
(cd "$work" && systemd-analyze verify ./*.service) >"$out" 2>&1 || status=$?
if [[ $status -ne 0 || -s $out ]]; then
    cat "$out" >&2
    echo "verify-units: systemd-analyze verify failed (exit $status) or warned" >&2
    exit 1
fi
# Again with every drop-in of deploy/systemd/ (the optional private-ipc.conf) applied to every
# unit, as deploy/README.md installs it: systemd-analyze reads `<unit>.d/*.conf` beside a unit.
dropins=(deploy/systemd/*.conf)
if [[ -e ${dropins[0]} ]]; then
    for unit in "${units[@]}"; do
        mkdir -p "$work/$(basename "$unit").d"
        cp "${dropins[@]}" "$work/$(basename "$unit").d/"
    done
    (cd "$work" && systemd-analyze verify ./*.service) >"$out" 2>&1 || status=$?
    if [[ $status -ne 0 || -s $out ]]; then
        cat "$out" >&2
        echo "verify-units: systemd-analyze verify with the drop-ins failed (exit $status) or warned" >&2
        exit 1
    fi
fi
echo "verify-units: ${#units[@]} units verified against $bin_dir: ${units[*]##*/}; again with the drop-ins ${dropins[*]##*/}"
