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
  # The FC groups read the flattened 2x4 bottlenecks of t and t' (the spatial layout carries
  # the rotation), reduced to 32 channels by a 1x1 conv: 2*2*4*32 = 512 inputs, 27.78 M
  # parameters in all (paper: ~27.6 M; separate: 28.95 M). All 512 channels would be
  # 8192 inputs and 39.6 M (docs/architecture.md, "Motion features and heads").
  motion_features: flatten
  motion_code_channels: 32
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
  precision: auto
