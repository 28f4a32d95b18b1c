# The run that produced src/descpp/weights/sift.safetensors (2-core CPU shared with the ORB run, one thread, fp32).
# The authors' defaults, except a shorter schedule that fits a CPU (batch 8, 50 warm-up steps, fresh
# random views every epoch) and three choices from short pilot runs scored on the validation photos
# (100 steps each, val MMA@3 after 50 steps, raw 0.861): lr 1e-3 / 10 bins / dropout 0.1 0.854,
# 40 bins 0.857, dropout 0 0.848, lr 1e-4 0.863. Every epoch after the first lowered val MMA, so
# the shipped file is the best validation epoch (best.safetensors), not the last step.
preset: sift
lr: 0.0001
weight_decay: 0.01
warmup_steps: 50
min_lr_ratio: 0.01
batch_size: 8
epochs: 5
pairs_per_epoch: 400
seed: 42
crop: 512
max_keypoints: 2048
loss_bins: 40           # FastAP histogram bins (the paper: 10); finer bins separate close negatives
dropout: 0.0
bf16: false          # bf16 autocast only pays on CPUs with AMX/AVX512-BF16 (the AMD EPYC these weights were trained on has neither)
checkpoint_every: 10
resample: true          # new random views every epoch (a fixed pool is memorised)
val_sequences: 8
threads: 1
