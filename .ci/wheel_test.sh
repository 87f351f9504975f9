#!/usr/bin/env bash
# The wheel, installed in a fresh virtual environment and run from an empty directory outside the
# checkout: everything the tool reads at run time must come from the installed package.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$work"' EXIT
# from the committed tree only (an in-tree build/lib could carry modules that no longer exist)
mkdir "$work/src"
git -C "$repo" archive HEAD | tar -x -C "$work/src"
"$repo/.venv/bin/python" -m pip wheel --quiet --no-deps -w "$work/dist" "$work/src"
whl="$(ls "$work"/dist/abc_depth-*.whl)"
python3 -m venv "$work/venv"
"$work/venv/bin/python" -m pip install --quiet "$whl"
mkdir "$work/empty" && cd "$work/empty"
ab="$work/venv/bin/abcdepth"
step() { echo "wheel: $*" >&2; }

step "a missing extra is one line naming it, exit 2"
set +e; out="$("$ab" verify --target arm --steps 10 2>&1)"; rc=$?; set -e
[ "$rc" -eq 2 ] && [ "$(printf '%s\n' "$out" | wc -l)" -eq 1 ] && printf '%s' "$out" | grep -q "abc-depth\[pil\]" \
  || { echo "wheel: expected one line naming the pil extra, exit 2; got rc=$rc: $out" >&2; exit 1; }

"$work/venv/bin/python" -m pip install --quiet "$whl[pil,sweep]"
step "generate";            "$ab" generate --out gen >/dev/null
step "verify (host)";       "$ab" verify --steps 2000 --json >/dev/null
step "verify --target arm"; "$ab" verify --target arm --steps 300 --json >/dev/null
step "sim --controller c";  "$ab" sim --controller c --duration 10 --json >/dev/null
step "sim --controller firmware"; "$ab" sim --controller firmware --duration 10 --json >/dev/null
step "sim --profile pid --controller c";  "$ab" sim --profile pid --controller c --duration 10 --json >/dev/null
step "sweep";               "$ab" sweep --n 4 --controllers c,pid --experiments e1 --workers 1 --out sw >/dev/null
test -s sw/summary.json
step "experiments";         "$ab" experiments --warmup 5 --out exp >/dev/null
test -s exp/report.md && grep -q "Table" exp/report.md
step "vehicle + log over a pty"
"$ab" vehicle --pty --duration 60 --speed 10 > vehicle.out 2> vehicle.err &
# wait for the vehicle's pty line (its first start builds the host port: generous on a loaded machine)
for _ in $(seq 1800); do [ -s vehicle.out ] && break; kill -0 $! 2>/dev/null || break; sleep 0.1; done
pty="$(head -1 vehicle.out)"
[ -n "$pty" ] || { echo "wheel: the vehicle printed no pty name; its stderr:" >&2; cat vehicle.err >&2; exit 1; }
"$ab" log --port "$pty" --out log.csv --duration 4 --quiet --json-summary > log.json
wait
python3 - <<'PY'
import csv, json
s = json.load(open("log.json"))
rows = list(csv.DictReader(open("log.csv")))
assert rows and s, (s, len(rows))
print(f"wheel: log kept {len(rows)} state rows", flush=True)
PY
step "ok: the installed wheel works from an empty directory"
