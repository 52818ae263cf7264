#!/usr/bin/env bash
# Pure behaviour cloning on the mission suite (issue 16 goal 1): suite demonstrations by the
# synthetic human under the "paper" profile -> LeRobot dataset -> the default policy -> ONNX
# -> `eval --suite` beside the PID expert and the demonstrator (failures included).
#
#   scripts/suite_cloning.sh [OUT] [DEMOS] [SEEDS]     # defaults: runs/suite-clone 30 10
#
# DEMOS recordings cycle through the six suite missions (record --suite: episode k flies
# mission k mod 6, seeds 0..DEMOS-1); the evaluation flies SEEDS episodes per mission and row
# on seeds 10000.. (none of them a demonstration's). The lead's full run: SEEDS=50.
set -euo pipefail
out=${1:-runs/suite-clone}
demos=${2:-30}
seeds=${3:-10}
py=${CYBERPILOT_PYTHON:-python}
cli() { "$py" -m pilot.cli "$@"; }

rm -rf "$out/raw" "$out/dataset" "$out/policy" "$out/eval"
mkdir -p "$out"
cli record --pilot synthetic --suite --episodes "$demos" --profile paper --no-camera --out "$out/raw"
cli convert "$out"/raw/*.mcap --to "$out/dataset" --no-video
cli train --dataset "$out/dataset" --out "$out/policy" --no-progress | tee "$out/train.json"
ckpt=$("$py" -c 'import json, sys; print(json.loads(open(sys.argv[1]).read().splitlines()[-1])["checkpoint"])' "$out/train.json")
cli export "$ckpt" "$out/policy.onnx"
cli eval --suite --policy "$out/policy.onnx" --episodes "$seeds" --seed 10000 --out "$out/eval" | tee "$out/eval.md"
