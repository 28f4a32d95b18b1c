#!/usr/bin/env bash
# Reproduces the shipped weights: bash scripts/train_shipped.sh orb|sift [OUT]
# Training images: photos and textures of Debian game/desktop artwork packages and opencv-doc
# (`descpp data gather`; the packages reserved for independent evaluation are refused, and every
# image is de-duplicated against scikit-image's evaluation photos). 32 of them are held out for
# validation (64 synthetic HPatches sequences), which alone picks the shipped epoch.
set -euo pipefail
preset="${1:?usage: train_shipped.sh orb|sift [OUT]}"
out="${2:-runs/$preset}"
pool=runs/pool
if [ ! -d "$pool/train" ]; then
  apt-get install -y -q --no-install-recommends redeclipse-data torcs-data trigger-rally-data megaglest-data \
      extremetuxracer-data desktop-base sway-backgrounds debian-edu-artwork opencv-doc
  descpp data gather --out "$pool/train" --val-out "$pool/val" --val-count 32 --seed 0
fi
descpp train --config "configs/${preset}_cpu.yaml" --data "homography:$pool/train" --val "$pool/val" \
    --out "$out" --resume
