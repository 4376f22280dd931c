#!/usr/bin/env bash
# The main job: record -> train -> predict on the built-in obstacle task, then record -> train -> execute
# with a perturbation on the default robot task (UR10 pick-and-place over a wall), leaving plots in plots/.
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
cnmp reproduce obstacle2d --run runs/obstacle2d --out reports
cnmp record ur10-pick-place --out datasets/ur10-pick-place.h5
cnmp train task=ur10-pick-place
cnmp execute runs/ur10-pick-place --params h_o=3,h_w=3 \
  --perturb "push:[0,0,-300]@0.15:0.3" --out plots/ur10-pick-place_push.h5 --plot plots/ur10-pick-place_push.png
