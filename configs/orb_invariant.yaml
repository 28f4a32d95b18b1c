# Issue 24's ORB campaign: fine-tunes the ORB weights shipped before it (campaign/orb_invariant/
# start.safetensors, which gain under illumination change but lose under roll, zoom and tilt) on the
# geometry of real use. Pairs are warped by a camera orbiting the plane: roll over the full circle,
# zoom 0.5-2x, tilt to 70 degrees; a third of the pairs are photometric-only, and only view B changes
# photometrically (HPatches' reference stays clean). A quarter of the images come from photographs
# (GCompris, Stellarium), the rest from the game and desktop artwork pool. Weights are snapshot every
# 50 steps (200 pairs) and chosen afterwards by `descpp select` on held-out photographs (never
# on scikit-image's).
preset: orb
init: campaign/orb_invariant/start.safetensors   # the ORB file shipped before the campaign (0ea6fa5)
lr: 0.0003
weight_decay: 0.01
warmup_steps: 50
min_lr_ratio: 0.05
batch_size: 4
epochs: 20
pairs_per_epoch: 600
seed: 24
crop: 384
max_keypoints: 1024
identity_fraction: 0.33
warp: orbit
max_rotation_deg: 180
max_zoom: 2.0
max_tilt_deg: 70
clean_reference: true
loss_bins: 40
boost_weight: 1.0
dropout: 0.0
bf16: auto              # bf16 autocast where the CPU multiplies bf16 natively (AMX / AVX512-BF16), fp32 elsewhere
checkpoint_every: 10
snapshot_every: 50
resample: true
threads: 1
