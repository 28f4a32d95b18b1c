#!/usr/bin/env bash
# Builds the training and validation pools of the shipped weights from Debian archives:
#
#   bash scripts/gather_pool.sh [POOL] [--depth]        # default POOL: runs/pool
#
# POOL/train   2,462 images of game and desktop artwork, opencv-doc    (training)
# POOL/val     32 of them held out                                      (held-out textures)
# POOL/photos  111 photographs (GCompris, Stellarium)                   (training)
# POOL/photos2 123 photographs (Scratch, KPhotoAlbum, ...)              (training)
# POOL/val_photos 66 photographs of other GCompris activities           (validation, descpp select)
# and runs/val16, the first 16 validation photographs (the quick invariance table). With --depth also
# runs/depth_synth (unless there), rendered rooms textured with the training photographs (the SIFT line's depth pairs).
#
# The archives are fetched with `apt-get download` into POOL/debs and read without installing
# them (only when POOL/photos2 is not there yet); `descpp data gather` refuses the packages reserved for evaluation and de-duplicates every
# image against scikit-image's photos (and the training photos against POOL/val_photos).
set -euo pipefail
pool=runs/pool
depth=0
for arg in "$@"; do
  if [ "$arg" = --depth ]; then depth=1; else pool="$arg"; fi
done
debs="$pool/debs"
staging="$pool/staging"
artwork="redeclipse-data torcs-data megaglest-data trigger-rally-data extremetuxracer-data desktop-base
         sway-backgrounds debian-edu-artwork opencv-doc"
photos="gcompris-qt-data stellarium-data scratch gnome-control-center-data lxqt-themes kphotoalbum
        psychtoolbox-3-common libjxl-testdata labelme-examples mrpt-common"
if [ -d "$pool/photos2" ]; then
  echo "$pool is gathered already (remove it to gather again)"
else
  mkdir -p "$debs"
  # shellcheck disable=SC2086  # the package lists are meant to split
  (cd "$debs" && { apt-get download $artwork $photos || { apt-get update -q && apt-get download $artwork $photos; }; })

  deb() { for name in "$@"; do printf -- '--package %s ' "$(ls "$debs/${name}"_*.deb | head -1)"; done; }
  # shellcheck disable=SC2046,SC2086
  descpp data gather $(deb $artwork) --out "$pool/train" --val-out "$pool/val" --val-count 32 --seed 0 \
      --staging "$staging"
  # shellcheck disable=SC2046
  descpp data gather $(deb gcompris-qt-data) --include 'explore_monuments|explore_farm_animals|explore_world_music' \
      --out "$pool/val_photos" --staging "$staging"
  # shellcheck disable=SC2046
  descpp data gather $(deb gcompris-qt-data stellarium-data) \
      --include '/(erase|explore_world_animals|categorization)/|stellarium/(landscapes|scenery3d)/' \
      --exclude "$pool/val_photos" --out "$pool/photos" --staging "$staging"
  # shellcheck disable=SC2046
  descpp data gather $(deb scratch gnome-control-center-data lxqt-themes kphotoalbum psychtoolbox-3-common) \
      --include '/Media/Backgrounds/|/pixmaps/faces/[^/]+\.jpg$|lxqt/wallpapers/(Butterfly|Valendas|after-the-rain|appleflower|beam|butterfly|cloud|drop|flowers|fog|this-is-not-windows)|kphotoalbum/demo/(?!qt-logo)[^/]+\.jpg$|konijntjes1024x768\.jpg|/stims/|AntiSaccade/img|SR-ResearchDemo/town\.jpg' \
      --exclude "$pool/val_photos" --out "$pool/photos2" --staging "$staging"
  # shellcheck disable=SC2046
  descpp data gather $(deb libjxl-testdata labelme-examples mrpt-common) \
      --include 'libjxl-testdata/jxl/(flower/|hdr_room)|/JPEGImages/|mrpt/datasets/stereo-calib/' \
      --exclude "$pool/val_photos" --out "$pool/photos2" --staging "$staging"

  mkdir -p runs/val16
  find "$pool/val_photos" -maxdepth 1 -type f ! -name '*.json' -printf '%f\n' | LC_ALL=C sort | head -16 |
      while read -r f; do cp "$pool/val_photos/$f" runs/val16/; done
fi

if [ "$depth" = 1 ] && [ ! -d runs/depth_synth ]; then
  mkdir -p runs/texpool && cp "$pool"/photos/*.png "$pool"/photos2/*.png runs/texpool/
  descpp data synth-megadepth --images runs/texpool --out runs/depth_synth --scenes 26 --views 8 \
      --size 640x480 --illumination 0.5 --seed 0
fi
for d in train val val_photos photos photos2; do
  echo "$pool/$d: $(find "$pool/$d" -maxdepth 1 -type f ! -name '*.json' | wc -l) images"
done
