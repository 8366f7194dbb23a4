data:
  height: 64
  width: 256
  src_offsets:
  - -1
  augment_color: true
  augment_prob: 0.5
  gamma_range:
  - 0.8
  - 1.2
  brightness_range:
  - 0.5
  - 2.0
  color_range:
  - 0.8
  - 1.2
  augment_flip: false
  num_parallel_calls: 2
  shuffle_buffer: 512
  cache: /tmp/exp/data/cache
  skip_unreadable: false
model:
  arch: combined
  encoder_widths:
  - 32
  - 64
  - 128
  - 256
  - 512
  - 512
  - 512
  encoder_kernels:
  - 5
  - 3
  - 3
  - 3
  - 3
  - 3
  - 3
  width_multiplier: 0.5
  num_blocks: 6
  num_scales: 4
  max_disparity: 0.3
  init_disparity: 0.02
  fc_units:
  - 256
  - 256
  motion_features: flatten
  motion_code_channels: 0
  pose_cnn_widths:
  - 16
  - 32
  - 64
  - 128
  - 256
  - 256
  - 256
  pose_cnn_kernels:
  - 7
  - 5
  - 3
  - 3
  - 3
  - 3
  - 3
  rotation_scale: 0.2
  translation_scale: 1.0
  init_fx_range:
  - 0.72
  - 0.8
  init_fy_range:
  - 2.2
  - 2.5
  init_x0_range:
  - 0.4
  - 0.44
  init_y0_range:
  - 0.35
  - 0.4
  intrinsics: learned
  calibration: []
  intrinsics_head: fc
  calibration_dates: []
loss:
  alpha: 0.85
  lambda_p: 1.0
  lambda_te: 1.0
  lambda_lr: 1.0
  lambda_r: 0.1
  num_scales: 4
  min_depth_m: 0.1
  max_depth_m: 200.0
  temporal_start_step: 0
  temporal_ramp_steps: 0
train:
  batch_size: 4
  steps: 1800
  learning_rate: 0.001
  lr_schedule: step
  lr_decay_rate: 0.3
  lr_decay_steps: 1200
  warmup_steps: 0
  beta_1: 0.9
  beta_2: 0.99
  clip_global_norm: 0.0
  lr_multipliers:
    intrinsics: 30.0
  lr_multiplier_steps: {}
  lr_start_steps:
    intrinsics: 600
  group_beta_1:
    intrinsics: 0.99
  precision: auto
  seed: 1
  log_every: 25
  image_every: 500
  val_every: 250
  val_batches: 8
  checkpoint_every: 500
  keep_checkpoints: 3
  on_nonfinite: stop
  strategy: default
  cluster_timeout_s: 600.0
  jit_compile: true
  observability_window: 200
