# A small configuration that learns visibly on a 2-core CPU in minutes (see README for the
# figures it reaches). Tuned on the synthetic default data.
data:
  cache: data/cache
  height: 64
  width: 256
  # One source per target, as the paper trains on pairs (t, t'): 1.3x cheaper per step than
  # (t-1, t+1), and the heads always see motion forward in time.
  src_offsets: [-1]
model:
  arch: combined
  encoder_widths: [32, 64, 128, 256, 512, 512, 512]
  encoder_kernels: [5, 3, 3, 3, 3, 3, 3]
  width_multiplier: 0.5
  num_blocks: 6
  fc_units: [256, 256]
  # The pose must reach ~1 m and a few 1e-2 rad per frame; these output scales let the FC
  # groups get there in a few hundred Adam steps. With 0.05 rad per unit the rotation head
  # woke up near step 900; with 0.2 near step 450 (the intrinsics wait for it).
  translation_scale: 1.0
  rotation_scale: 0.2
  # Random initial intrinsics, drawn away from KITTI-like values so that convergence is
  # visible (KITTI scaled: fx/W 0.58, fy/H 1.92, x0/W 0.49, y0/H 0.46).
  init_fx_range: [0.72, 0.80]
  init_fy_range: [2.2, 2.5]
  init_x0_range: [0.55, 0.60]
  init_y0_range: [0.55, 0.60]
  # The step is compiled with XLA (train.jit_compile), where the forward-convolution
  # gradients measured no faster (307 against 309 ms a step, one process, AMD EPYC AVX2);
  # TensorFlow's keep the rounding that the preset's figures were measured with.
  conv_gradients: tensorflow
loss:
  num_scales: 4
train:
  batch_size: 4
  steps: 1800
  learning_rate: 0.001
  # Constant, then x0.3 for the last third: the intrinsics cross their true value fast and
  # the smaller step keeps them from overshooting.
  lr_schedule: step
  lr_decay_steps: 1200
  lr_decay_rate: 0.3
  # A linear warm-up over the first 200 steps: at Adam's full step from step 1 the FC groups
  # learn the mean motion by killing the pair-to-pair part of their input, and on some seeds
  # the pose head never woke again (results/motion_code_collapse, "Learning-rate warm-up").
  # Over training seeds 0-2 on the demo's data it gave fx 2.3-2.5 %, x0 2.5-2.7 % and a mean
  # t_ate of 1.04-1.76 m, against 1.9-7.9 %, 2.5-4.5 % and 1.39-4.45 m without.
  warmup_steps: 200
  # Intrinsics frozen while depth and pose settle (before the pose head predicts rotation
  # they drift along the loss's flat directions), then learned 30x faster with a long
  # momentum: their gradient is mostly noise around a small mean (eq. 9's weak signal).
  lr_start_steps: {intrinsics: 600}
  lr_multipliers: {intrinsics: 30.0}
  group_beta_1: {intrinsics: 0.99}
  # XLA: 0.305 s a step against 0.36 without, measured in one run on a 2-core AMD EPYC
  # (AVX2); compiling the step costs ~28 s once.
  jit_compile: true
  log_every: 25
  val_every: 250
  checkpoint_every: 500
