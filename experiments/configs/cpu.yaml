# A small configuration that learns visibly on a 2-core CPU in minutes (see README for the
# figures it reaches). Tuned on the synthetic default data.
data:
  height: 64
  width: 256
  src_offsets: [-1, 1]
model:
  arch: combined
  encoder_widths: [32, 64, 128, 256, 512, 512, 512]
  encoder_kernels: [5, 3, 3, 3, 3, 3, 3]
  width_multiplier: 0.5
  num_blocks: 6
  fc_units: [256, 256]
loss:
  num_scales: 4
train:
  batch_size: 4
  steps: 3000
  learning_rate: 0.001
  lr_schedule: constant
  log_every: 25
  val_every: 250
  checkpoint_every: 500
