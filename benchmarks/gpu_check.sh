#!/usr/bin/env bash
# One prepared GPU check for a lent CUDA machine (target: < 8 minutes). From the repository root:
#   bash benchmarks/gpu_check.sh
# Installs the project, runs the CUDA-marked tests, then the synthetic demo and (when present)
# ../shared/data/tum_fr1_rpy in real-time mode on cuda, the per-stage profile, and the server
# benchmark; prints FPS-equivalent, RT-factor, % frames processed, ms per localization, ATE, and
# the camera-rate columns (share of frames posed on arrival, pose latency p50/p95, frames late).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-out/gpu_check}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
bash scripts/install.sh dev,server,client
PY=.venv/bin/python
$PY -c "import torch; assert torch.cuda.is_available(), 'torch sees no CUDA device'; print(torch.cuda.get_device_name())"
timeout 120 $PY -m pytest -q -m cuda tests || echo "CUDA tests FAILED"
timeout 120 .venv/bin/aceslam demo --out "$OUT/demo" --device cuda --no-progress || echo "demo FAILED"
if [ -d ../shared/data/tum_fr1_rpy ]; then
  timeout 120 .venv/bin/aceslam run --tum ../shared/data/tum_fr1_rpy --out "$OUT/rpy" --device cuda --no-progress || echo "fr1/rpy FAILED"
fi
timeout 90 $PY benchmarks/stage_profile.py --device cuda --json "$OUT/profile.json" || echo "profile FAILED"
$PY - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
print("| run | FPS-eq | RT-factor | % frames | ms reloc | ATE kf (m) | online ATE (m) | % posed on arrival | latency p50/p95 ms | late | ATE posed (m) |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for name in ("demo", "rpy"):
    p = out / name / "summary.json"
    if p.is_file():
        s = json.loads(p.read_text())
        g = lambda k: s.get(k)
        pct = 100.0 * g("frames_processed") / max(1, g("frames_total"))
        c = g("camera_rate") or {}
        print(f"| {name} | {g('fps_equivalent')} | {g('rt_factor')} | {pct:.0f} | "
              f"{(g('ms') or {}).get('relocalize')} | {g('ate_rmse_m')} | {g('online_ate_rmse_m')} | "
              f"{100 * c.get('share_posed', 0):.0f} | {c.get('latency_ms_p50')}/{c.get('latency_ms_p95')} | "
              f"{c.get('frames_late')} | {c.get('posed_ate_rmse_m')} |")
PY
timeout 120 $PY benchmarks/server.py --device cuda --quick 2>/dev/null || echo "server benchmark skipped/failed"
