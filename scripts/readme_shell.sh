#!/usr/bin/env bash
# Runs README.md's "Composing in the shell" block verbatim, as a user would paste it, in a
# scratch copy of the repository root (only testdata/ is needed), with the tools of BIN first on
# the PATH. Any failing line fails the script (bash -euo pipefail), so the README cannot drift.
#   scripts/readme_shell.sh [BIN]      BIN: the directory with the built tools (target/release)
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
bin="$(cd "${1:-${CARGO_TARGET_DIR:-$here/target}/release}" && pwd)"
work="$(mktemp -d "${TMPDIR:-/tmp}/readme-shell.XXXXXX")"
trap 'rm -rf "$work"' EXIT
# the block: from the first ```sh after the heading to the closing ```
awk '/^## Composing in the shell/{h=1} h&&/^```sh/{b=1;next} b&&/^```/{exit} b{print}' \
  "$here/README.md" > "$work/block.sh"
[ -s "$work/block.sh" ] || { echo "readme_shell: no shell block under 'Composing in the shell' in README.md" >&2; exit 1; }
cp -r "$here/testdata" "$work/testdata"
cd "$work"
PATH="$bin:$PATH" bash -euo pipefail -x block.sh
echo "readme_shell: the $(grep -c . block.sh) lines of README.md's shell block ran without error"
