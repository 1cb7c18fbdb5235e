#!/usr/bin/env bash
# The wheel as users get it: build it from a clean copy of the source tree (so no stale build/
# output of the checkout can slip in), install it with its dependencies into a fresh venv outside
# the checkout (torch pinned by constraints.txt), and from a directory outside the checkout make
# both envs and act once with a planner and an RL policy (.ci/wheel_smoke.py).
# Usage: .ci/wheel_check.sh [python]   (the python that builds; default python3)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
py="${1:-python3}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
start=$SECONDS

mkdir "$tmp/src"
tar -C "$root" -cf - \
    --exclude=./.git --exclude='./.venv*' --exclude=./build --exclude=./dist --exclude=./runs \
    --exclude=./data --exclude='*.egg-info' --exclude=__pycache__ --exclude='.*_cache' . \
    | tar -C "$tmp/src" -xf -
"$py" -m pip wheel -q --no-deps -w "$tmp/dist" "$tmp/src"
wheel=("$tmp"/dist/smppi_gym-*.whl)
echo "wheel: $(basename "${wheel[0]}") ($(du -h "${wheel[0]}" | cut -f1)), built at $((SECONDS - start)) s"

"$py" -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q --no-compile -c "$root/constraints.txt" "${wheel[0]}"
echo "installed into a fresh venv at $((SECONDS - start)) s"

mkdir "$tmp/work"
cd "$tmp/work"
# The script goes in on stdin, so sys.path[0] is this empty directory, not .ci/.
"$tmp/venv/bin/python" - "$root" "${wheel[0]}" < "$root/.ci/wheel_smoke.py"
echo "wheel check passed in $((SECONDS - start)) s"
