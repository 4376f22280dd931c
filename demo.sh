#!/usr/bin/env bash
# The main job on the built-in obstacle task: record -> train -> predict, leaving plots in plots/.
set -euo pipefail
cd "$(dirname "$0")"
scripts/setup.sh
source .venv/bin/activate
set -x
cnmp record obstacle2d --out datasets/obstacle2d.h5
cnmp inspect datasets/obstacle2d.h5
cnmp train task=obstacle2d "$@"
cnmp predict runs/obstacle2d --cond t=0.2,x=0.2,y=-0.37 --out plots/obstacle2d_intermediate.csv \
  --plot plots/obstacle2d_intermediate.png
cnmp predict runs/obstacle2d --cond t=1,x=1,y=0.13 --plot plots/obstacle2d_end.png
cnmp predict runs/obstacle2d --demo demo_6 --plot plots/obstacle2d_valid_demo.png
python scripts/evaluate_obstacle2d.py runs/obstacle2d --data datasets/obstacle2d.h5
