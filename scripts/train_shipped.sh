#!/usr/bin/env bash
# Reproduces the last stage of the shipped weights: bash scripts/train_shipped.sh orb|sift [OUT]
#
# The shipped files are the end of the invariance campaign (issue 24; the model card follows it
# segment by segment): each stage starts from the file the stage before it committed under
# campaign/. This runs the last stage from its committed start and validates the step that was
# shipped with `descpp select` (both halves of 132 held-out sequences and the invariance table):
#   orb:  campaign/orb_invariant/unmatched_mutual32_orbit05.safetensors (uo), half camera-orbit
#         pairs, the mutual unmatched term at weight 32, the paper's view size (512 px crops, up to
#         2,048 keypoints); shipped at step 1000 (4,000 pairs; segment 18, u512)
#   sift: campaign/sift_invariant/photos_depth.safetensors, a quarter rendered depth pairs, the
#         mutual term at weight 128; shipped at step 200 (800 pairs; segment 13, sm128)
# The pools come from Debian archives (scripts/gather_pool.sh; the reserved evaluation packages
# are refused). On one CPU thread: ORB about 90 minutes, SIFT about 15 (and the pools, the depth renderer), plus the selection.
set -euo pipefail
preset="${1:?usage: train_shipped.sh orb|sift [OUT]}"
out="${2:-runs/shipped_$preset}"
pool=runs/pool
photos="homography:$pool/train,$pool/photos@0.33,$pool/photos2@0.33"
common=(--val "$pool/val_photos" --val-sequences 48 --no-val-invariance --lr 0.0001 --warmup-steps 20
        --order-jitter --snapshot-every 50 --unmatched-term mutual --nce-temperature 0.02 --out "$out" --resume)
case "$preset" in
  orb)
    bash scripts/gather_pool.sh "$pool"
    descpp train --config configs/orb_cpu.yaml --init campaign/orb_invariant/unmatched_mutual32_orbit05.safetensors \
        --data "$photos" --orbit-fraction 0.5 --zoom-jitter 2 --pairs-per-epoch 800 --epochs 10 \
        --crop 512 --max-keypoints 2048 --unmatched-weight 32.0 --max-steps 1000 "${common[@]}"
    step=1000 ;;
  sift)
    bash scripts/gather_pool.sh "$pool" --depth
    descpp train --config configs/sift_cpu.yaml --init campaign/sift_invariant/photos_depth.safetensors \
        --data "$photos" --mix-data "megadepth:runs/depth_synth@0.25" --orbit-fraction 0.5 \
        --pairs-per-epoch 400 --epochs 10 --unmatched-weight 128.0 --max-steps 200 "${common[@]}"
    step=200 ;;
  *) echo "usage: train_shipped.sh orb|sift [OUT]" >&2; exit 2 ;;
esac
descpp select "$out" --preset "$preset" --val "$pool/val_photos" \
    --weights "$out/snapshots/step_$(printf '%06d' "$step").safetensors"
echo "the shipped file's counterpart: $out/selected.safetensors (src/descpp/weights/$preset.safetensors)"
