#!/usr/bin/env bash
# Reproduces the shipped weights: bash scripts/train_shipped.sh orb|sift [OUT]
# Training photos: opencv-doc's sample photos (Debian package opencv-doc), minus the images
# reserved for independent evaluation and minus the validation images below.
set -euo pipefail
preset="${1:?usage: train_shipped.sh orb|sift [OUT]}"
out="${2:-runs/$preset}"
src=/usr/share/doc/opencv-doc/examples/data
[ -d "$src" ] || { echo "install Debian's opencv-doc first: apt-get install opencv-doc" >&2; exit 1; }
train="$out/images/train"; val="$out/images/val"
mkdir -p "$train" "$val"
for f in aero1.jpg aero3.jpg apple.jpg baboon.jpg basketball1.png board.jpg building.jpg \
         butterfly.jpg cards.png chicky_512.png fruits.jpg leuvenA.jpg licenseplate_motion.jpg \
         messi5.jpg orange.jpg pic2.png pic4.png rubberwhale1.png smarties.png starry_night.jpg \
         stuff.jpg HappyFish.jpg; do cp "$src/$f" "$train/"; done
for f in home.jpg box_in_scene.png ela_original.jpg squirrel_cls.jpg; do cp "$src/$f" "$val/"; done
# Plus the photos of OpenCV's HTML documentation (JPEGs over 60 kB), minus the reserved images
# and any copy of the validation or scikit-image evaluation photos.
find /usr/share/doc/opencv-doc -iname "*.jpg" -size +60k \
  | grep -viE "graf|aloe|suzanne|home|box_in_scene|ela_|squirrel|astronaut|coffee|chelsea|rocket|motorcycle|camera|brick|gravel|grass|retina|hubble" \
  | while read -r f; do cp "$f" "$train/doc_$(basename "$f")"; done
descpp train --config "configs/${preset}_cpu.yaml" --data "homography:$train" --val "$val" \
    --out "$out" --resume
