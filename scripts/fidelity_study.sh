#!/bin/bash
# The soil convergence study, one `softtrack fidelity` invocation after another into one study folder
# (each case is cached by its settings hash, so a rerun resumes; the shipped 1 cm curves count as done).
# Run it in the background on one core:  nohup nice -n 10 scripts/fidelity_study.sh runs/fidelity &
# Times are this project's 2-core CPU (one core per case): 4 cm ~1 min a case, 2 cm ~6 min, 1 cm 15-45 min.
set -u
OUT=${1:-runs/fidelity}
F="${SOFTTRACK:-.venv/bin/softtrack} fidelity --out $OUT --force"
step() { echo "$1 $(date +%H:%M:%S)"; shift; $F "$@" || echo "step failed: $*"; }
step a  --materials sand mud --soles plate foot --voxels 0.04 0.02 --hold-load-n 163.5          # ~30 min
step m1 --materials sand --soles plate --voxels 0.04 0.02 --collider-margin-voxels -0.25 --no-drag
step b  --materials sand mud --soles foot --voxels 0.01 --speeds-mps 0.05 0.1 --hold-load-n 163.5  # ~35 min
step m2 --materials sand --soles plate --voxels 0.01 --collider-margin-voxels -0.25 --no-drag    # ~25 min
step e  --materials sand mud --depths 0.06 --soles foot --voxels 0.01 --hold-load-n 163.5        # ~25 min
step x1 --materials sand mud --soles plate foot --voxels 0.04 --iterations 100 250 --hold-load-n 163.5
step x2 --materials sand --soles plate --voxels 0.04 --bed.x -0.41 0.49 --bed.y -0.4 0.4
step x3 --materials sand --soles plate --voxels 0.04 --particles-per-voxel 3
step x4 --materials sand mud --soles plate foot --voxels 0.08 --hold-load-n 163.5
step x5 --materials sand mud --soles hull --voxels 0.04 0.02 --hold-load-n 163.5
step y1 --materials sand --soles plate --voxels 0.02 --iterations 100 250
step y2 --materials sand mud --soles plate --voxels 0.01 --hold-load-n 163.5
step y3 --materials sand mud --depths 0.06 --soles foot --voxels 0.04 0.02 --hold-load-n 163.5
echo "done $(date +%H:%M:%S)"
