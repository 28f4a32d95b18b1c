# The run behind src/descpp/weights/sift.safetensors (runs/sift/paper): 2-core Intel Sapphire
# Rapids, one thread, a second run (ORB) beside it, bf16 autocast (AMX). The paper's loss (FastAP +
# booster) from the identity start; see the README's equal-compute table for what else was tried.
preset: sift
lr: 0.001
weight_decay: 0.01
warmup_steps: 50
min_lr_ratio: 0.01
batch_size: 4
epochs: 12
pairs_per_epoch: 600    # one validation every 150 steps
seed: 42
crop: 384
max_keypoints: 1024
identity_fraction: 0.5  # photometric-only pairs, as HPatches' illumination half and consecutive SLAM frames
loss_bins: 40           # FastAP histogram bins (the paper: 10)
boost_weight: 1.0
dropout: 0.0
bf16: auto              # bf16 autocast where the CPU multiplies bf16 natively (AMX / AVX512-BF16), fp32 elsewhere
checkpoint_every: 20
resample: true          # new random views every epoch
val_sequences: 64
threads: 1
