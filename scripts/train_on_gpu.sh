#!/usr/bin/env bash
# Continue CLGo training on one GPU for a fixed wall time, from the shipped weights.
#
#   scripts/train_on_gpu.sh OUTDIR [MINUTES=8] [DEVICE=cuda] [WORKERS=auto]
#
# Stage 2 and stage 1 train side by side in two processes (each stage at its own speed), each
# with half of the CPU cores rendering frames; both stop (after a checkpoint) at MINUTES of wall
# time. OUTDIR gets s1/ and s2/ (checkpoint.pt, log.csv, train.log) and clgo.pt, the merged fp16
# weights. Run it again with the same OUTDIR to continue both runs (--resume).
set -euo pipefail
out=${1:?usage: scripts/train_on_gpu.sh OUTDIR [MINUTES] [DEVICE] [WORKERS]}
minutes=${2:-8}
device=${3:-cuda}
cores=$(nproc)
workers=${4:-$(( cores > 3 ? cores / 2 - 1 : 0 ))}
cd "$(dirname "$0")/.."
py=${PYTHON:-python}
init=perception/clgo/weights/clgo.pt
amp=()
[ "$device" = cuda ] && amp=(--amp)
common=(--device "$device" --workers "$workers" --threads 2 --max-minutes "$minutes" --init "$init" --resume
        --ckpt-minutes 2 "${amp[@]}")
mkdir -p "$out/s1" "$out/s2"
$py -m perception.clgo.train --out "$out/s2" --stage 2 --batch 64 --lr 1e-3 --steps 200000 \
  "${common[@]}" "${@:5}" > "$out/s2/train.log" 2>&1 &
p2=$!
$py -m perception.clgo.train --out "$out/s1" --stage 1 --batch 32 --lr 3e-4 --steps 200000 \
  "${common[@]}" "${@:5}" > "$out/s1/train.log" 2>&1 &
p1=$!
status=0
wait $p2 || status=$?
wait $p1 || status=$?
if [ $status -ne 0 ]; then
  tail -n 20 "$out/s1/train.log" "$out/s2/train.log" >&2
  exit $status
fi
$py -m perception.clgo.train --export "$out/clgo.pt" --out "$out/s1" --stage2-from "$out/s2"
