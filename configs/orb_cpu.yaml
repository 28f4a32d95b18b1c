# The run that produced src/descpp/weights/orb.safetensors (2-core CPU, two threads, fp32).
# The authors' defaults, except a shorter schedule that fits a CPU (batch 8, 50 warm-up steps, fresh
# random views every epoch), a finer FastAP histogram and no dropout: the previous run with the
# paper's 10 bins and dropout 0.1 reached val MMA@3 0.648 at best (raw 0.655), this one 0.654.
# The shipped file is the best validation epoch (best.safetensors), not the last step.
preset: orb
lr: 0.001
weight_decay: 0.01
warmup_steps: 50
min_lr_ratio: 0.01
batch_size: 8
epochs: 9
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
threads: 2
