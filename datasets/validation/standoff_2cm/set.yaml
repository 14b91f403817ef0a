# The tracker's 2 cm standoff diagnostic set (tracker issue #4). Definitions only: the configurations are
# generated, so the set is reproducible from this file and a seed (`--seed` overrides `seed`).
format: insertkit-validation/1
name: standoff_2cm
# Configurations: insertkit.board.config.random_trial_set(seed, n, plug) -- random board pose, 1-5 NIC
# cards and 1-2 SC ports on random rails with random translations/yaws, a random target module and port.
seed: 2026
n: 100
plug: mixed            # sfp | sc | mixed (the target's plug type)
# Where the arm is: the plug tip on the target port's axis, this far before the mouth (teleported by IK,
# with the trial's grasp noise drawn from the configuration's seed).
standoff_m: 0.02
frames: 4              # tracker updates per configuration
# Between frames the arm "hovers": each frame's TCP pose is the standoff pose moved by a small random
# twist (per-axis sigmas, TCP frame). The tracker is told the TCP pose it gets (forward kinematics).
hover_pos_sigma_m: 0.0002
hover_rot_sigma_rad: 0.0005
camera_scale: 1.0      # the cell's 1152 x 1024 wrist cameras
image_noise_sigma: 2.0 # Gaussian sensor noise per frame, uint8 levels (learned detector)
oracle:                # the oracle detector's injected errors (pixels of the full-resolution cameras)
  sigma_px: 0.5
  outlier_fraction: 0.0
  outlier_px: [8.0, 80.0]
  dropout: 0.0
