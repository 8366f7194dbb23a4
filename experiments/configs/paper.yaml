# The paper's settings (Chen et al., IROS 2021): 512x256, full widths, batch 4,
# Adam(0.9, 0.99), lr 1e-3 gradually decreased. A GPU job.
data:
  height: 256
  width: 512
  src_offsets: [-1, 1]
model:
  arch: combined
  encoder_widths: [32, 64, 128, 256, 512, 512, 512]
  encoder_kernels: [7, 5, 3, 3, 3, 3, 3]
  width_multiplier: 1.0
  num_blocks: 7
  fc_units: [512, 512]
loss:
  num_scales: 4
train:
  batch_size: 4
  steps: 250000
  learning_rate: 0.001
  lr_schedule: exponential
  lr_decay_rate: 0.5
  lr_decay_steps: 50000
  warmup_steps: 1000
  clip_global_norm: 10.0
  precision: float32
