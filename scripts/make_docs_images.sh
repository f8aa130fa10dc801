#!/usr/bin/env bash
# Regenerates docs/fig2.png (the five cases) and docs/replay.png (a headless
# rerun screenshot of a replay) with the project's own commands.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
bash scripts/setup_system.sh
tmp=$(mktemp -d)
export XDG_CONFIG_HOME="$tmp/config" XDG_DATA_HOME="$tmp/data" RERUN_ANALYTICS=0
.venv/bin/quasirigid-sim paper --out "$tmp/paper" >/dev/null
.venv/bin/quasirigid-sim run --preset case_e --t-end 120 --mcap "$tmp/e.mcap" --no-progress >/dev/null
.venv/bin/quasirigid-sim replay "$tmp/e.mcap" --rrd "$tmp/e.rrd" >/dev/null
.venv/bin/quasirigid-sim screenshot "$tmp/e.rrd" --at 25 --out "$tmp/replay.png" --window-size 1200x640 >/dev/null
.venv/bin/python - "$tmp" <<'PY'
import sys
from PIL import Image
tmp = sys.argv[1]
for src, dst, scale in ((f"{tmp}/paper/fig2.png", "docs/fig2.png", 2 / 3), (f"{tmp}/replay.png", "docs/replay.png", 0.6)):
    im = Image.open(src).convert("RGB")
    im = im.resize((int(im.width * scale), int(im.height * scale)), Image.LANCZOS)
    im.quantize(colors=128).save(dst, optimize=True)
    print("wrote", dst, im.size)
PY
rm -rf "$tmp"
