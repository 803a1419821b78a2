# Every setting of the pipeline. Lengths in mm, angles in degrees, forces in N.
# Change one with `dvc exp run -S section.key=value`; each stage reads only its own sections.

# Who runs a stage's independent runs (method x run, the first-plane plannings): not a DVC param,
# since the outputs are the same whoever runs them (src/pipeline/executor.py; README "Many cores").
compute:
  workers: auto               # local worker processes; auto: the cores this machine gives us; 1: in the stage's process
  scheduler: ""               # a Dask scheduler (tcp://host:8786) to run on its cluster; "": $DASK_SCHEDULER_ADDRESS or local
  threads_per_worker: auto    # numba/torch/BLAS threads per worker; auto: cores / workers locally, 1 on a cluster

# The objects: two watertight meshes each (STL, OBJ or PLY), in mm, in the object frame
# (origin at the centre of the base's bottom face, +z up through the material).
# Add an object by dropping its two meshes into data/objects/ and naming them here;
# relative paths are from the folder `grind` runs in (the repository root under DVC).
# base_top_mm (optional): height of the base's top face, recorded in the metadata.
objects:
  A:
    initial: data/objects/A_initial.stl
    target: data/objects/A_target.stl
    base_top_mm: 12.0
  B:
    initial: data/objects/B_initial.stl
    target: data/objects/B_target.stl
    base_top_mm: 12.0
  C:
    initial: data/objects/C_initial.stl
    target: data/objects/C_target.stl
    base_top_mm: 12.0

prepare:
  n_points: 2048          # D: surface points per cloud (paper: fixed D)
  seed: 0                 # sampling seed; the same seed gives the same clouds
  oversample: 16          # uniform samples per kept point before farthest-point thinning
  roll_bounds_deg: [-25.0, 25.0]   # paper's parameter table
  pitch_bounds_deg: [-25.0, 25.0]  # paper's parameter table
  z_margin_mm: 0.5        # z range starts this far below the deepest plane touching the target
  tilt_grid: 21           # tilts per axis used to find the z range
  z_bounds_mm: {}         # optional per-object override of the derived z range, e.g. {A: [22.0, 31.0]}

# The virtual grinding cell (src/pipeline/sim/resistance.py). Fixed before any method is
# evaluated. F_n = k / S_g * V (1 + gamma V); dz = F_n / K(roll) + noise,
# K(roll) = K0 exp(kappa sin(roll)); protective stop above force_limit_n.
sim:
  specific_energy: 120.0      # k: N per mm of removal depth at 1 m/s of belt (PLA-like polymer, WA#80 belt)
  belt_speed_mps: 12.0        # S_g: belt speed, m/s
  force_ratio: 0.6            # lambda = F_t / F_n
  clogging_per_mm: 0.15       # gamma: super-linear force growth (friction heat, belt clogging), 1/mm
  stiffness_n_per_mm: 20.0    # K0: robot stiffness along the belt normal at zero roll, N/mm
  stiffness_roll_gain: 0.8    # kappa: posture dependence (x2 stiffness between roll -25 and +25 deg)
  noise_std_mm: 0.05          # Gaussian deviation noise, mm
  force_limit_n: 45.0         # protective stop above this normal force (V_geom about 3 mm)
  stop_residual: 0.02         # fraction of the commanded depth still removed when stopped
  sensor_noise_mm: 0.0        # noise on the observed cloud, mm (off by default)

# MPC (paper, section III-B and the project page's parameter table).
mpc:
  optimizer: random_shooting  # random_shooting (the paper) or cem (ours, same budget)
  n_samples: 1000             # K: candidate sequences per planning step
  horizon: 5                  # H
  overcut_penalty: 1000.0     # cost of a step whose predicted plane cuts the target
  stop_price: 1.0             # ours: safety price of one protective stop, in shape-error units (mm^2), once per stop
  stop_cost: survival         # survival (ours): step tau counts with P(no stop before it), a stopped branch holds its
                              # shape; expected: each step alone, P x (shape before + price) + (1 - P) x shape after
  execute_first_cut: true     # ours: execute the best sequence from its first plane that cuts (an idle plane changes
                              # nothing, so the rest is predicted the same); false: its first plane (the paper)
  depth_sampling: fixed       # fixed: z from the object's z range (the paper); surface (ours): a fraction of
                              # the way from the shape's top along the normal down to depth_margin_mm below
                              # the target's top: every plane cuts, none only over-cuts (the method
                              # Proposed-surface runs it beside Proposed; planners compares both)
  depth_margin_mm: 0.5        # surface only: as prepare.z_margin_mm, the depth allowed below the target's top
  finish_improvement_mm2: 0.002  # finished when no candidate lowers the predicted shape error by more
  beta: 0.0                   # variance reduction factor (simulation: 0)
  cem_iterations: 4           # CEM only: populations of n_samples / cem_iterations
  cem_elite_frac: 0.1         # CEM only: fraction kept as elites
  icem_iterations: 4          # iCEM only: populations per plan, shrinking by icem_decay, summing to n_samples
  icem_elite_frac: 0.1        # iCEM only: elites as a fraction of the first population
  icem_keep_elites_frac: 0.3  # iCEM only: elites carried to the next iteration and, shifted, to the next step
  icem_noise_beta: 2.0        # iCEM only: noise colour along the horizon, power ~ 1/f^beta (Pinneri et al. 2020: 2)
  icem_decay: 1.25            # iCEM only: population decay gamma (Pinneri et al. 2020: 1.25)
  mppi_iterations: 2          # MPPI only: weighted-mean updates per plan, n_samples - 1 split over them
  mppi_temperature: 1.0       # MPPI only: lambda in units of the population's cost spread (10th percentile - min)
  mppi_noise_std_frac: 0.25   # MPPI only: perturbation std as a fraction of the bounds' width
  backend: auto               # auto (torch on CUDA, else compiled CPU kernels), fast or torch

# CSDM: GP regression of the deviation (paper, section III-A-2).
csdm:
  inputs: [V_geom, roll]      # simulation inputs; real robot: [V_geom, w, h, d, roll, pitch]
  n_restarts: 1               # marginal-likelihood optimiser restarts per fit
  stop_c: 10.0                # protective-stop model (ours): inverse L2 strength of its logistic fit

# Initial random data (Algorithm 1, lines 4-11), one data set per seed of mbrl.seeds.
collect:
  object: A                   # the object MBRL learns on
  n_init: 15                  # N_init random cutting surfaces
  volume_range_mm: [0.0, 4.0] # their V_geom range (simulation)

# MBRL episodes (Algorithm 1, lines 12-24): a DVC matrix over seeds and alphas.
mbrl:
  seeds: [0, 1, 2]            # three initial data sets
  alphas: [0.3, 3.0]          # variance scale alpha (paper, simulation: 3.0)
  n_episodes: 12              # N_episode: 15 + 12 x 40 = 495 steps of data, the paper's 0.5K
  steps: 40                   # T

# DirectReg (paper, section VI-B): MPC with a transition model and no cutting model, a point-cloud
# auto-encoder (PointNet encoder, MLP decoder, Chamfer loss) and a latent transition z' = z + f(z, a)
# (src/pipeline/directreg/). Data: the simulator under uniform random actions within the action
# bounds, episodes of T steps from the initial shape; stored as float16 offsets of N-point clouds
# in a compressed .npz: measured on A 72 B per step at 4.5K steps (0.3 MB), 69 at 91K (6.3 MB);
# 910K steps ~ 65 MB on disk. long_runs: true (the default) adds, measured on 2 cores, 16 min:
# data L 4.2, AB 0.9, AC 1.0; training L 3.1, AB 3.9, AC 1.8; their evaluations ~1.5 (the
# baselines stage); training and planning use a GPU if present.
# Planning: the same MPC, optimizer, K, H and cost as Proposed, the decoded clouds in place of the
# CSAM's predictions, no variance or stop term.
directreg:
  points: 256                 # N: points per cloud (the simulator's 2048 by farthest-point sampling)
  latent: 64                  # size of the latent vector
  encoder_widths: [32, 64]    # PointNet's shared per-point MLP, then max-pool and a linear head
  decoder_widths: [32, 32]    # shared per-point MLP of [point of s_t, z_t, z'] to the point's move (starts at 0)
  transition_widths: [256, 256]   # f: z' = z + f(z, a normalised by the action bounds)
  batch_size: 128
  learning_rate: 0.001        # Adam
  val_fraction: 0.05          # last episodes of each object held out: early stopping and the reported scores
  eval_every: 100             # one training rule for every variant: validate every 100 gradient steps,
  patience: 10                # stop after 10 validations without a lower one-step validation Chamfer,
  max_train_s: 240            # or after 240 s of training (wall clock; on 2 cores every variant stops by patience first), keeping the best
  max_steps: 0                # cap on the gradient steps (0: none)
  seed: 0                     # training seed (weights, batches)
  data_seed: 0                # data seed: with the object and episode number, every episode's
  episode_steps: 40           # T of the random episodes (= evaluate.steps)
  threads: 1                  # torch CPU threads for training (S: 5500 batches in 173 s; 2 threads were 3x slower per batch, measured earlier)
  overcut: plane              # plane: the commanded plane cuts the target (every method's check); decoded: a decoded point
                              # moves into it. Measured on A with the earlier decoder (M, one run of 40 steps): decoded at 0.2
                              # or 0.5 mm let 13-15 cuts ruin the part (up to 0.9 mm deep; its 0.25 mm RMS error hid them), plane none
  overcut_tolerance_mm: 0.5   # decoded only: a predicted point deeper than in the state by more than this
  long_runs: true             # also train long_variants, DirectReg-L (910K steps), -AB and -AC (91K of A + 91K of B or C); false: S and M only
  generalize_model: DirectReg-M   # DirectReg-A on B and C is this model (91K steps of A)
  variants:                   # objects: whose episodes; steps: per object (the only difference between the trainings)
    DirectReg-S: {objects: [A], steps: 4500, alias: S}
    DirectReg-M: {objects: [A], steps: 91000, alias: M}
  long_variants:              # the long runs: trained only with long_runs: true
    DirectReg-L: {objects: [A], steps: 910000, alias: L}
    DirectReg-AB: {objects: [A, B], steps: 91000, alias: M}
    DirectReg-AC: {objects: [A, C], steps: 91000, alias: M}

# Task performance on the training object (paper, Fig. 8 and Table I).
evaluate:
  object: A
  alpha: 3.0                  # which alpha's CSDMs Proposed uses
  steps: 40                   # T
  runs: 6                     # per method; Proposed: last two episodes' CSDM x 3 seeds
  reference_margin: 0.15      # reference line 15 % above Proposed-GT's mean final error
  seed: 1000                  # seeds of the evaluation runs (simulator noise and planning)
  methods: [Random, Geometric, Proposed, Proposed-surface, Proposed-paper, Proposed-GT]
  first_step_plannings: 600   # plannings from the initial shape for the first-plane distribution
  overcut_tolerance_mm: 0.1   # a cut this shallow into the target is within a 3D printer's layer and sanding; deeper ruins the part

# Generalization (paper, Figs. 9-10): the CSDM learned on collect.object, unchanged.
generalize:
  objects: [B, C]
  alpha: 3.0                  # which alpha's CSDMs Proposed uses
  steps: 40                   # T
  runs_per_model: 2           # final CSDM of each seed, twice: 6 runs
  reference_margin: 0.15
  seed: 2000
  methods: [Random, Geometric, Proposed, Proposed-surface, Proposed-paper, Proposed-GT]
  overcut_tolerance_mm: 0.1   # a cut this shallow into the target is within a 3D printer's layer and sanding; deeper ruins the part

# The learned baselines' evaluation (grind baselines): on each object, as many runs with the same
# seeds as the other methods there (evaluate on the training object, generalize elsewhere).
baselines:
  objects: [A, B, C]

# MFRL-SAC (paper, section VI-B): stable-baselines3's Soft Actor-Critic, model-free, on the
# simulator's Gymnasium env (src/pipeline/sac). Observation: the surface's height above the
# target at probes_per_side^2 probes, plus t/T; reward: the decrease of the shape error over the
# initial one, an over-cutting step costing overcut_penalty (the MPC cost's shape, scaled).
sac:
  object: A                   # the object it trains on (the paper: A)
  total_steps: 91000          # environment steps, all envs together (the paper: 91K)
  steps: 40                   # T per episode (as evaluate.steps); the T-th step is terminal
  action: surface             # 3rd action: surface (ours): fraction of the way from the shape's top along the
                              # normal down to the target's; bounds (the paper): z within the object's bounds
  seed: 0                     # SAC(seed=...) and the envs (env i reset with seed + i)
  n_envs: 4                   # envs stepped side by side in one process (DummyVecEnv)
  net_arch: [64, 64]          # hidden layers of the actor and of each critic
  learning_rate: 0.001        # Adam step size: the sweep's best (reports/sac/sweep.json: 2.098 at 15K steps against 2.192 at SB3's 3e-4)
  buffer_size: 100000         # replay capacity, >= total_steps: nothing is forgotten
  batch_size: 256             # transitions per gradient step (SB3's default)
  learning_starts: 1000       # uniform random actions before the first update
  train_freq: 1               # update every vectorised step (n_envs transitions) ...
  gradient_steps: 2           # ... with this many gradient steps: 1 per 2 transitions, 45.5K in all
  gamma: 0.99                 # discount
  tau: 0.005                  # target-critic averaging rate (SB3's default)
  probes_per_side: 8          # 8 x 8 = 64 probe heights over the target's xy extent
  probe_radius_mm: 3.0        # a probe's height: the highest point within this xy distance
  overcut_penalty: 1.0        # reward cost of an over-cutting step, in initial shape errors: what a whole episode
                              # can gain (the MPC's 1000 mm^2, ~100 here, makes SAC's critics swing; sac/env.py)
  reward_scale: 1.0           # every reward times this (the entropy term does not scale: sets exploration; grind sac-sweep)
  eval_every: 5000            # snapshot evaluation every 5000 steps and at the end; the best is kept (0: the final)
  eval_episodes: 2            # deterministic episodes per snapshot evaluation, from fixed seeds (+80 env steps each)
  log_every: 1000             # MLflow: episode returns, shape errors, over-cuts and losses every 1000 steps
  device: auto                # auto: CUDA when there is one, else CPU
  torch_threads: 1            # small networks train fastest on one CPU thread (the env uses the other core)

# MFRL-SAC given a fair chance (`grind sac-sweep`, not a stage of `dvc repro`; its table, run while sac.learning_rate was 3e-4, is
# reports/sac/sweep.json, in the report): each setting is the sac section with these keys changed,
# trained from the same seed for total_steps steps and scored by its best snapshot's final shape error.
sac_sweep:
  total_steps: 15000          # per setting (the paper's 91K would take the 7 settings about 2 CPU-hours)
  eval_every: 5000            # snapshot evaluations (2 deterministic episodes each)
  settings:
    as configured: {}
    reward x10: {reward_scale: 10.0}
    reward x0.1: {reward_scale: 0.1}
    lr 1e-3: {learning_rate: 0.001}
    lr 1e-4: {learning_rate: 0.0001}
    wide 256x256: {net_arch: [256, 256]}
    probes 12x12: {probes_per_side: 12}

# Planners by budget (ours): the final shape error against K with Proposed-GT's model, so
# only the planner differs. All four planners over fixed z (the paper's sampling); random
# shooting also over surface depths: about 9 CPU-minutes in all. Every planner under both
# samplings would take about 20 (every surface candidate cuts material: at K = 1000 a surface
# plan takes about 8x a fixed one's time).
planners:
  object: A
  budgets: [62, 125, 250, 500, 1000]  # K: candidates per plan, over all of a planner's iterations
  planners: [random_shooting, cem@fixed, icem@fixed, mppi@fixed]  # a plain name runs under every depth_samplings entry
  depth_samplings: [fixed, surface]
  runs: 6                     # per planner, sampling and K; run r meets the same simulator noise everywhere
  steps: 40                   # T (= evaluate.steps)
  seed: 4000                  # seeds of the runs (simulator noise and planning)

# --- Real grinding cells (RECORDING.md): recordings in, the next cut out ---------------------
# `grind ingest`, `grind train`, `grind plan` and `grind record` (the virtual robot cell).

# How a cell's recordings are read (ROS 1 .bag, ROS 2 sqlite3 or mcap folders).
recording:
  scan_topic: /grinding/scan                 # sensor_msgs/msg/PointCloud2
  command_topic: /grinding/command           # geometry_msgs/msg/PoseStamped
  wrench_topic: /grinding/wrench             # geometry_msgs/msg/WrenchStamped
  stop_topic: /grinding/protective_stop      # std_msgs/msg/Bool or ur_dashboard_msgs/msg/SafetyMode (a UR driver's safety_mode)
  tf_topic: /tf                              # tf2_msgs/msg/TFMessage: moving frames (world -> tool0); optional (a v1 bag has none)
  tf_static_topic: /tf_static                # tf2_msgs/msg/TFMessage: fixed frames (the clamp, the camera and its optical frame)
  frame_id: workpiece         # the tf tree carries scans, commands and wrenches into it (no tree: they must be in it)
  tf_tolerance_s: 0.1         # a stamp farther than this outside a moving transform's samples makes its step unusable, s
  force_limit_n: 50.0         # stop detection from the force where a bag has no stop topic (= robot_cell.force_limit_n)
  min_scan_points: 500        # a scan with fewer valid points is unusable
  state_points: 1024          # D of the planner on a cell: registered scans are thinned to this

# Planning on a cell: the project page's robot settings.
cell_planning:
  alpha: 12.0                 # variance scale (paper, real robot)
  beta: 2.0                   # variance reduction factor (paper, real robot)
  steps: 30                   # T (paper, real robot)
  random_volume_range_mm: [0.1, 2.0]   # V_geom range of random initial cuts (paper, real robot)
  finish_improvement_mm2: 0.002        # finished when no plane lowers the shape error by more
  stop_cost: survival         # survival: the expected cost weighed over the horizon by P(no stop yet), stop_price per stop;
                              # expected: the simulation's step-level form (on the robot cell it got Proposed stuck on
                              # stops); constant: + stop_penalty x P(stop) per step (src/pipeline/planning/cell_cost.py)
  stop_penalty: 1000.0        # constant only
  stop_price: 10.0            # expected and survival: safety price of one stop on a cell, mm^2 (about half A's visible initial error)

# The virtual robot cell (src/pipeline/sim/robot_cell.py, normal_axis.py), after the paper's robot
# experiment. F_n = k / S_g * V (1 + gamma V) (A / A_ref)^zeta with V the mean depth and A the contact
# area of the actual cut; the position loop is a spring K(roll, pitch) = K0 exp(kappa_r sin roll +
# kappa_p sin pitch) along the belt normal. control: hybrid (the paper's section VII-A): the robot
# settles where K dz = F_n while that force is under the set-point, and above it yields until the
# actual cut pushes the set-point; the protective stop is a separate limit on the first-contact
# transient K dz_spring (a deep command presses as under position control before the slower,
# F/T-filtered force loop yields), and a stopped step keeps what it cut before the stop tripped.
# control: position is the cell before issue 19 (pure spring, stop at 20 N on the settled force,
# 2 % of the depth kept): -S robot_cell.control=position -S robot_cell.force_limit_n=20
# (POSITION_PROFILE in src/pipeline/sim/cell_model.py). Fixed before any method is evaluated: the
# set-point, stiffness and stop limit were fitted to Table III's Geometric row only by
# `python scripts/calibrate_cell.py` (reports/calibration/robot-cell.json: Geometric's first cuts on
# A deviate 3.05 +- 0.15 mm with a prediction error rate of 59.6 +- 2.1 %, paper 6.85 +- 1.30 mm and
# 27.0 +- 5.4 %; no cell reaches both on our A, whose Geometric cut is only about 5 mm deep).
robot_cell:
  specific_energy: 120.0      # k: N per mm of depth at 1 m/s (PLA-like polymer on a WA#80 belt)
  belt_speed_mps: 12.0        # S_g: belt speed (the paper's BDS-100 belt grinder)
  force_ratio: 0.6            # lambda = F_t / F_n
  clogging_per_mm: 0.15       # gamma: super-linear growth with depth (friction heat, clogging), 1/mm
  contact_area_ref_mm2: 400.0 # A_ref: contact area of area factor 1 (a 20 x 20 mm face)
  contact_area_exponent: 0.5  # zeta: more grains engage over a larger contact, sub-linearly
  stiffness_n_per_mm: 11.5    # K0: a UR5e holding a part at arm's length is soft. Calibrated: Table III cannot
                              # tell it (a force-capped cut lands where the cut pushes the set-point, at any K; 8-24
                              # N/mm fit alike), so the earlier cell's value is kept; at 11.5 the transient of
                              # Geometric's first cuts (32.5 N at most) stays well under the stop
  stiffness_roll_gain: 0.8    # kappa_r: the wrist takes a rolled load (x1.40 at +25 deg)
  stiffness_pitch_gain: 0.5   # kappa_p: elbow and shoulder take a pitched load (x1.24 at +25 deg)
  noise_std_mm: 0.1           # deviation noise of a contact
  control: hybrid             # hybrid (the paper's robot) or position (the cell before issue 19)
  force_setpoint_n: 26.0      # calibrated: the force loop holds the cut at 26 N, so Geometric's straight cut to the
                              # crown (about 5 mm deep over the 24 x 24 mm top) keeps a 1.7 mm layer and deviates
                              # 3.05 mm: the least misfit to Table III among cells whose first cuts are force-capped,
                              # uninterrupted and deviate >= 3 mm (issue 19); 27 N gives 2.998 mm
  force_limit_n: 50.0         # protective stop on the first-contact transient K dz_spring: the UR5e F/T sensor's
                              # force range (datasheet: 50 N), the most the protection reading it can see; Table III
                              # bounds it only from below (Geometric's first cuts press 32.5 N and were not stopped)
  stop_residual: 0.02         # position control only: fraction of the commanded depth removed when stopped
  stop_overshoot: 1.05        # on a stop the force rises to this multiple of the limit
  wrench_rate_hz: 500.0       # F/T sensor rate (a UR5e's built-in sensor)
  contact_duration_s: 1.5     # one grinding pass
  ramp_s: 0.3                 # force ramp entering and leaving the belt (the engagement a stop interrupts)
  force_noise_n: 3.5          # F/T force noise per axis and sample: the UR5e datasheet's F/T sensor force precision
                              # (Universal Robots, UR5e technical specifications, "Force/torque sensor, tool flange":
                              # range 50 N, precision 3.5 N, accuracy 4.0 N), taken as one standard deviation
  torque_noise_nm: 0.2        # F/T torque noise per axis and sample: the same datasheet's torque precision (range
                              # 10 N m, precision 0.2 N m, accuracy 0.3 N m)

# Its 3D sensor (src/pipeline/sim/scanner.py), and the view `grind plan` compares a scan with.
scanner:
  position_mm: [0.0, -70.0, 110.0]  # optical centre: above and in front of the part
  look_at_mm: [0.0, 0.0, 7.0]
  up: [0.0, 0.0, 1.0]
  fov_deg: 28.0               # frames the 40 mm part: about 10.5K hits on object A
  width_px: 160
  height_px: 120
  depth_noise_mm: 0.03        # along each ray (a YCAM3D-class structured-light sensor)
  pose_error_deg: 0.5         # largest rotation of a scan's pose error (RECORDING.md)
  pose_error_mm: 0.5          # largest translation of a scan's pose error (RECORDING.md)

# The paper's robot experiment (section VII) on the virtual robot cell, every session recorded
# as a bag and ingested (the bag is the only way data reaches the model). T, alpha, beta:
# cell_planning; the planner: mpc; the cell: robot_cell and scanner.
robot:
  object: A                   # the object MBRL learns on
  seeds: [0, 1, 2]            # three initial data sets
  n_init: 60                  # N_init random cuts (paper, real robot: 60, V_geom in [0.1, 2.0])
  init_session_steps: 30      # ... recorded as sessions of at most this many steps
  n_episodes: 4               # N_episode (ours): 60 + 4 x 30 = 180 steps of data
  inputs:
    6in: [V_geom, w, h, d, roll, pitch]   # the paper's robot CSDM (Proposed)
    2in: [V_geom, roll]                   # ours: does the contact area earn its place? (Proposed-2in)
  format: ros2-sqlite3        # container of the bags the robot stages write
  objects: [A, B, C]          # evaluated objects; B and C use the CSDM from A
  runs: 6                     # per method and object
  seed: 3000                  # seeds of the evaluation runs
  reference_margin: 0.15      # reference line 15 % above Proposed's mean final error
  methods: [Random, Geometric, Proposed, Proposed-2in, Proposed-paper]   # Proposed-paper: its own chain (robot-mbrl-paper), the paper's planner
  overcut_tolerance_mm: 0.1   # a cut this shallow into the target is within a 3D printer's layer and sanding; deeper ruins the part

# --- Documented experiments (docs/experiments.md): each entry is one run of ------------------
# `dvc exp run --queue -n <name> -S key=value ... <its group's stages>` (`grind experiments queue`, then
# `dvc queue start -j 1`); `grind experiments collect` writes reports/experiments.json, whose
# tables the report shows when it exists. No stage reads this section.
# Stop at F_n = 10 V (1 + 0.15 V) = force_limit_n: V_geom 3.08 mm at 45 N, 2.54 at 35 N, 2.24 at 30 N.
robustness:
  cells:                      # the stop model and MPC penalties were chosen on the default cell: do the orderings survive?
    stiff-0.7: {sim.stiffness_n_per_mm: 14.0}   # a robot 30 % softer: every cut deviates 1 / 0.7 = 1.43 x further
    limit-35N: {sim.force_limit_n: 35.0}        # the stop trips at V_geom 2.54 mm instead of 3.08
    noise-0.15: {sim.noise_std_mm: 0.15}        # three times the cell's deviation noise
  softer:                     # MBRL's first episode on a softer robot with a lower force limit
    softer: {sim.stiffness_n_per_mm: 12.0, sim.force_limit_n: 30.0}   # stop at V_geom 2.24 mm: 1.8 of the initial cuts' 4 mm range past it, not 0.9
  statistics:                 # the paper's 6 runs per method against 30
    runs30: {evaluate.runs: 30, generalize.runs_per_model: 10}   # Proposed: last 10 episodes' CSDMs x 3 seeds on A; final CSDM x 10 on B, C
  stages:                     # the DVC stages each group's experiments run (with what they need); a group not listed runs everything
    cells: [evaluate, generalize]       # the simulated A, B, C: 15.5-17 min a cell on 2 cores (measured), against ~56 for every stage
    softer: [mbrl]                      # MBRL's learning curves: 3.5 min
    statistics: [evaluate, generalize]  # 30 runs per method on A, B, C: 35 min
