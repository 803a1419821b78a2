# The pipeline: prepare -> collect -> mbrl -> evaluate -> generalize -> report, and beside it
# the robot experiment: robot-collect -> robot-mbrl -> robot-evaluate (-> report).
# Every stage is one `grind` command; paths live here and reach the code as arguments.
# `dvc repro` runs it on params.yaml; `dvc exp run -S key=value` changes one setting.
stages:
  prepare:
    cmd: grind prepare --params params.yaml --out-dir data/clouds --timing reports/timings/prepare.json
    deps:
      - data/objects
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/objects
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/prepare.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/constants.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/types.py
    params:
      - objects
      - prepare
    outs:
      - data/clouds
      - reports/timings/prepare.json:
          cache: false

  collect:
    matrix:
      seed: ${mbrl.seeds}
    cmd: >-
      grind collect --params params.yaml --clouds-dir data/clouds --seed ${item.seed}
      --out data/collect/seed${item.seed}.parquet --timing reports/timings/collect-seed${item.seed}.json
    deps:
      - data/clouds
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/planning
      - src/pipeline/sim
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/collect.py
      - src/pipeline/stages/command.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/seeds.py
      - src/pipeline/tracking.py
      - src/pipeline/types.py
    params:
      - collect
      - sim
    outs:
      - data/collect/seed${item.seed}.parquet
      - reports/timings/collect-seed${item.seed}.json:
          cache: false

  mbrl:
    # Every (seed, alpha) of mbrl.seeds x mbrl.alphas, the runs fanned out over the executor
    # (compute); {tag} (seed0-alpha3.0) and {seed} are filled per run.
    cmd: >-
      grind mbrl --params params.yaml --clouds-dir data/clouds --data data/collect/seed{seed}.parquet
      --out-dir models/csdm/${collect.object}/{tag} --curve reports/mbrl/{tag}.json
      --headline reports/headline/mbrl/{tag}.json --timing reports/timings/mbrl.json
    deps:
      - data/clouds
      - data/collect
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/planning
      - src/pipeline/sim
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/mbrl.py
      - src/pipeline/stages/run_paths.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/seeds.py
      - src/pipeline/tracking.py
      - src/pipeline/types.py
    params:
      - collect.object
      - mbrl.seeds
      - mbrl.alphas
      - mbrl.n_episodes
      - mbrl.steps
      - mpc
      - csdm
      - sim
    outs:
      - models/csdm/${collect.object}
      - reports/timings/mbrl.json:
          cache: false
      - reports/mbrl:
          cache: false
    metrics:
      - reports/headline/mbrl:
          cache: false

  mbrl-paper:
    # The paper's method learned by the paper's planner (Proposed-paper): episodes planned by random
    # shooting over the fixed z range with the paper's cost, the first plane executed, no stop model.
    # Every seed of mbrl.seeds at evaluate's alpha, fanned out as mbrl's.
    cmd: >-
      grind mbrl --params params.yaml --clouds-dir data/clouds --data data/collect/seed{seed}.parquet
      --alpha ${evaluate.alpha} --planner paper --out-dir models/csdm-paper/${collect.object}/{tag}
      --curve reports/mbrl-paper/{tag}.json --headline reports/headline/mbrl-paper/{tag}.json
      --timing reports/timings/mbrl-paper.json
    deps:
      - data/clouds
      - data/collect
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/planning
      - src/pipeline/sim
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/mbrl.py
      - src/pipeline/stages/run_paths.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/seeds.py
      - src/pipeline/tracking.py
      - src/pipeline/types.py
    params:
      - collect.object
      - evaluate.alpha
      - mbrl.seeds
      - mbrl.n_episodes
      - mbrl.steps
      - mpc
      - csdm
      - sim
    outs:
      - models/csdm-paper/${collect.object}
      - reports/timings/mbrl-paper.json:
          cache: false
      - reports/mbrl-paper:
          cache: false
    metrics:
      - reports/headline/mbrl-paper:
          cache: false

  evaluate:
    cmd: >-
      grind evaluate --params params.yaml --clouds-dir data/clouds
      --models-dir models/csdm/${collect.object} --paper-models-dir models/csdm-paper/${collect.object}
      --metrics-out reports/metrics/${evaluate.object}.json
      --curves-out reports/curves/${evaluate.object}.csv
      --runs-out reports/runs/${evaluate.object}.parquet
      --shapes-dir reports/shapes/${evaluate.object}
      --first-actions-out reports/first_actions/${evaluate.object}.csv
      --headline-dir reports/headline/${evaluate.object}
      --timing reports/timings/evaluate.json
    deps:
      - data/clouds
      - models/csdm/${collect.object}
      - models/csdm-paper/${collect.object}
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/planning
      - src/pipeline/sim
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/evaluate.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/constants.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/tracking.py
      - src/pipeline/types.py
    params:
      - evaluate
      - mbrl.seeds
      - mpc
      - sim
    outs:
      - reports/runs/${evaluate.object}.parquet
      - reports/shapes/${evaluate.object}
      - reports/first_actions/${evaluate.object}.csv
      - reports/timings/evaluate.json:
          cache: false
      - reports/metrics/${evaluate.object}.json:
          cache: false
    metrics:
      - reports/headline/${evaluate.object}:
          cache: false
    plots:
      - reports/curves/${evaluate.object}.csv:
          cache: false

  generalize:
    foreach: ${generalize.objects}
    do:
      cmd: >-
        grind generalize --params params.yaml --object ${item} --clouds-dir data/clouds
        --models-dir models/csdm/${collect.object} --paper-models-dir models/csdm-paper/${collect.object}
        --metrics-dir reports/metrics --curves-dir reports/curves --runs-dir reports/runs
        --shapes-dir reports/shapes --headline-dir reports/headline
        --timing reports/timings/generalize-${item}.json
      deps:
        - data/clouds
        - models/csdm/${collect.object}
        - models/csdm-paper/${collect.object}
        - src/pipeline/algorithms
        - src/pipeline/geometry
        - src/pipeline/io
        - src/pipeline/models
        - src/pipeline/objects
        - src/pipeline/planning
        - src/pipeline/sim
        - src/pipeline/stages/__init__.py
        - src/pipeline/stages/command.py
        - src/pipeline/stages/evaluate.py
        - src/pipeline/stages/generalize.py
        - src/pipeline/__init__.py
        - src/pipeline/cli.py
        - src/pipeline/config.py
        - src/pipeline/console.py
        - src/pipeline/constants.py
        - src/pipeline/errors.py
        - src/pipeline/allocator.py
        - src/pipeline/executor.py
        - src/pipeline/run_names.py
        - src/pipeline/tracking.py
        - src/pipeline/types.py
      params:
        - generalize
        - mbrl.seeds
        - mpc
        - sim
      outs:
        - reports/runs/${item}.parquet
        - reports/shapes/${item}
        - reports/timings/generalize-${item}.json:
            cache: false
        - reports/metrics/${item}.json:
            cache: false
      metrics:
        - reports/headline/${item}:
            cache: false
      plots:
        - reports/curves/${item}.csv:
            cache: false

  planners:
    cmd: >-
      grind planners --params params.yaml --clouds-dir data/clouds
      --out reports/metrics/planners.json --timing reports/timings/planners.json
    deps:
      - data/clouds
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/planning
      - src/pipeline/sim
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/planners.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/tracking.py
      - src/pipeline/types.py
    params:
      - planners
      - mpc
      - sim
    outs:
      - reports/metrics/planners.json:
          cache: false
      - reports/timings/planners.json:
          cache: false

  sac-train:
    cmd: >-
      grind sac-train --params params.yaml --clouds-dir data/clouds --out-dir models/sac/MFRL-SAC
      --curve reports/sac/learning_curve.csv --timing reports/timings/sac-train.json
    deps:
      - data/clouds
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/planning
      - src/pipeline/sac
      - src/pipeline/sim
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/sac.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/tracking.py
      - src/pipeline/types.py
    params:
      - sac
      - sim
    outs:
      - models/sac/MFRL-SAC
      - reports/timings/sac-train.json:
          cache: false
      - reports/sac/learning_curve.csv:
          cache: false
      - reports/sac/snapshots.csv:
          cache: false

  # DirectReg: one data set, one training and one model folder per variant. directreg.variants (S, M)
  # always; directreg.long_variants (L, AB, AC) write a "skipped" marker in a second unless
  # directreg.long_runs is true. Only the long groups read long_runs: flipping it reruns them (and what
  # depends on their outputs), never S or M.
  directreg-data:
    foreach: ${directreg.variants}
    do:
      cmd: >-
        grind directreg-data --params params.yaml --clouds-dir data/clouds --variant ${key}
        --out data/directreg/${key}.npz --timing reports/timings/directreg-data-${key}.json
      deps:
        - data/clouds
        - src/pipeline/directreg
        - src/pipeline/geometry
        - src/pipeline/io
        - src/pipeline/models
        - src/pipeline/objects
        - src/pipeline/sim
        - src/pipeline/stages/__init__.py
        - src/pipeline/stages/command.py
        - src/pipeline/stages/directreg_data.py
        - src/pipeline/__init__.py
        - src/pipeline/cli.py
        - src/pipeline/config.py
        - src/pipeline/console.py
        - src/pipeline/errors.py
        - src/pipeline/allocator.py
        - src/pipeline/executor.py
        - src/pipeline/run_names.py
        - src/pipeline/tracking.py
        - src/pipeline/types.py
      params:
        - directreg.variants.${key}
        - directreg.points
        - directreg.episode_steps
        - directreg.data_seed
        - sim
      outs:
        - data/directreg/${key}.npz
        - reports/timings/directreg-data-${key}.json:
            cache: false

  directreg-train:
    foreach: ${directreg.variants}
    do:
      cmd: >-
        grind directreg-train --params params.yaml --variant ${key} --data data/directreg/${key}.npz
        --out-dir models/directreg/${key} --metrics reports/directreg/${key}.json
        --timing reports/timings/directreg-train-${key}.json
      deps:
        - data/directreg/${key}.npz
        - src/pipeline/directreg
        - src/pipeline/geometry
        - src/pipeline/io
        - src/pipeline/models
        - src/pipeline/objects
        - src/pipeline/sim
        - src/pipeline/stages/__init__.py
        - src/pipeline/stages/command.py
        - src/pipeline/stages/directreg_data.py
        - src/pipeline/stages/directreg_train.py
        - src/pipeline/__init__.py
        - src/pipeline/cli.py
        - src/pipeline/config.py
        - src/pipeline/console.py
        - src/pipeline/errors.py
        - src/pipeline/allocator.py
        - src/pipeline/executor.py
        - src/pipeline/run_names.py
        - src/pipeline/tracking.py
        - src/pipeline/types.py
      params:
        - directreg.variants.${key}
        - directreg.points
        - directreg.latent
        - directreg.encoder_widths
        - directreg.decoder_widths
        - directreg.transition_widths
        - directreg.batch_size
        - directreg.learning_rate
        - directreg.val_fraction
        - directreg.eval_every
        - directreg.patience
        - directreg.max_train_s
        - directreg.max_steps
        - directreg.seed
        - directreg.threads
        - directreg.overcut
        - directreg.overcut_tolerance_mm
      outs:
        - models/directreg/${key}
        - reports/timings/directreg-train-${key}.json:
            cache: false
        - reports/directreg/${key}.json:
            cache: false

  directreg-data-long:
    foreach: ${directreg.long_variants}
    do:
      cmd: >-
        grind directreg-data --params params.yaml --clouds-dir data/clouds --variant ${key}
        --out data/directreg/${key}.npz --timing reports/timings/directreg-data-${key}.json
      deps:
        - data/clouds
        - src/pipeline/directreg
        - src/pipeline/geometry
        - src/pipeline/io
        - src/pipeline/models
        - src/pipeline/objects
        - src/pipeline/sim
        - src/pipeline/stages/__init__.py
        - src/pipeline/stages/command.py
        - src/pipeline/stages/directreg_data.py
        - src/pipeline/__init__.py
        - src/pipeline/cli.py
        - src/pipeline/config.py
        - src/pipeline/console.py
        - src/pipeline/errors.py
        - src/pipeline/allocator.py
        - src/pipeline/executor.py
        - src/pipeline/run_names.py
        - src/pipeline/tracking.py
        - src/pipeline/types.py
      params:
        - directreg.long_variants.${key}
        - directreg.points
        - directreg.episode_steps
        - directreg.data_seed
        - directreg.long_runs
        - sim
      outs:
        - data/directreg/${key}.npz
        - reports/timings/directreg-data-${key}.json:
            cache: false

  directreg-train-long:
    foreach: ${directreg.long_variants}
    do:
      cmd: >-
        grind directreg-train --params params.yaml --variant ${key} --data data/directreg/${key}.npz
        --out-dir models/directreg/${key} --metrics reports/directreg/${key}.json
        --timing reports/timings/directreg-train-${key}.json
      deps:
        - data/directreg/${key}.npz
        - src/pipeline/directreg
        - src/pipeline/geometry
        - src/pipeline/io
        - src/pipeline/models
        - src/pipeline/objects
        - src/pipeline/sim
        - src/pipeline/stages/__init__.py
        - src/pipeline/stages/command.py
        - src/pipeline/stages/directreg_data.py
        - src/pipeline/stages/directreg_train.py
        - src/pipeline/__init__.py
        - src/pipeline/cli.py
        - src/pipeline/config.py
        - src/pipeline/console.py
        - src/pipeline/errors.py
        - src/pipeline/allocator.py
        - src/pipeline/executor.py
        - src/pipeline/run_names.py
        - src/pipeline/tracking.py
        - src/pipeline/types.py
      params:
        - directreg.long_variants.${key}
        - directreg.points
        - directreg.latent
        - directreg.encoder_widths
        - directreg.decoder_widths
        - directreg.transition_widths
        - directreg.batch_size
        - directreg.learning_rate
        - directreg.val_fraction
        - directreg.eval_every
        - directreg.patience
        - directreg.max_train_s
        - directreg.max_steps
        - directreg.seed
        - directreg.threads
        - directreg.overcut
        - directreg.overcut_tolerance_mm
        - directreg.long_runs
      outs:
        - models/directreg/${key}
        - reports/timings/directreg-train-${key}.json:
            cache: false
        - reports/directreg/${key}.json:
            cache: false

  # The learned baselines on every object, paired run by run with Proposed's evaluation runs:
  # DirectReg-S/M (-L) and MFRL-SAC on A; DirectReg-A (-AB/-AC) on B and C.
  baselines:
    foreach: ${baselines.objects}
    do:
      cmd: >-
        grind baselines --params params.yaml --object ${item} --clouds-dir data/clouds --reports-dir reports
        --directreg-dir models/directreg --sac-dir models/sac/MFRL-SAC
        --headline-dir reports/headline/baselines-${item} --timing reports/timings/baselines-${item}.json
      deps:
        - data/clouds
        - models/directreg
        - models/sac/MFRL-SAC
        - reports/metrics/${item}.json
        - reports/runs/${item}.parquet
        - src/pipeline/algorithms
        - src/pipeline/directreg
        - src/pipeline/geometry
        - src/pipeline/io
        - src/pipeline/models
        - src/pipeline/objects
        - src/pipeline/planning
        - src/pipeline/sac
        - src/pipeline/sim
        - src/pipeline/stages/__init__.py
        - src/pipeline/stages/baselines.py
        - src/pipeline/stages/command.py
        - src/pipeline/stages/evaluate.py
        - src/pipeline/__init__.py
        - src/pipeline/cli.py
        - src/pipeline/config.py
        - src/pipeline/console.py
        - src/pipeline/constants.py
        - src/pipeline/errors.py
        - src/pipeline/allocator.py
        - src/pipeline/executor.py
        - src/pipeline/run_names.py
        - src/pipeline/tracking.py
        - src/pipeline/types.py
      params:
        - baselines
        - directreg
        - sac.object
        - evaluate
        - generalize
        - mbrl.seeds
        - mpc
        - sim
      outs:
        - reports/runs/baselines-${item}.parquet
        - reports/shapes/baselines-${item}
        - reports/timings/baselines-${item}.json:
            cache: false
        - reports/metrics/baselines-${item}.json:
            cache: false
      metrics:
        - reports/headline/baselines-${item}:
            cache: false
      plots:
        - reports/curves/baselines-${item}.csv:
            cache: false

  # The paper's robot experiment on the virtual robot cell: every session a bag, ingested.
  # The seeds are independent runs of the executor (compute): {seed} and {tag} are filled per run.
  robot-collect:
    cmd: >-
      grind robot-collect --params params.yaml --clouds-dir data/clouds
      --bags-dir data/robot/collect/seed{seed} --out data/robot/collect/seed{seed}.parquet
      --timing reports/timings/robot-collect.json
    deps:
      - data/clouds
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/perception
      - src/pipeline/planning
      - src/pipeline/sim
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/robot_collect.py
      - src/pipeline/stages/run_paths.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/constants.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/tracking.py
      - src/pipeline/types.py
    params:
      - objects
      - robot
      - recording
      - cell_planning
      - robot_cell
      - scanner
      - mpc
    outs:
      - data/robot/collect
      - reports/timings/robot-collect.json:
          cache: false

  # Every chain robot.methods evaluates (6in: Proposed, 2in: Proposed-2in, paper-6in: Proposed-paper,
  # learned with the paper's planner) for every seed, the runs fanned out over the executor.
  robot-mbrl:
    cmd: >-
      grind robot-mbrl --params params.yaml --clouds-dir data/clouds
      --data data/robot/collect/seed{seed}.parquet --bags-dir data/robot/mbrl/{tag}
      --out-dir models/robot/${robot.object}/{tag} --curve reports/robot/mbrl/{tag}.json
      --headline reports/headline/robot-mbrl/{tag}.json --timing reports/timings/robot-mbrl.json
    deps:
      - data/clouds
      - data/robot/collect
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/perception
      - src/pipeline/planning
      - src/pipeline/sim
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/robot_mbrl.py
      - src/pipeline/stages/run_paths.py
      - src/pipeline/stages/train.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/constants.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/tracking.py
      - src/pipeline/types.py
    params:
      - objects
      - robot
      - recording
      - cell_planning
      - robot_cell
      - scanner
      - mpc
      - csdm
    outs:
      - data/robot/mbrl
      - models/robot/${robot.object}
      - reports/timings/robot-mbrl.json:
          cache: false
      - reports/robot/mbrl:
          cache: false
    metrics:
      - reports/headline/robot-mbrl:
          cache: false

  robot-evaluate:
    foreach: ${robot.objects}
    do:
      cmd: >-
        grind robot-evaluate --params params.yaml --object ${item} --clouds-dir data/clouds
        --models-dir models/robot/${robot.object} --bags-dir data/robot/eval/${item}
        --metrics-out reports/metrics/robot-${item}.json --curves-out reports/curves/robot-${item}.csv
        --runs-out reports/runs/robot-${item}.parquet --shapes-dir reports/shapes/robot-${item}
        --headline-dir reports/headline/robot-${item}
        --timing reports/timings/robot-evaluate-${item}.json
      deps:
        - data/clouds
        - models/robot/${robot.object}
        - src/pipeline/algorithms
        - src/pipeline/geometry
        - src/pipeline/io
        - src/pipeline/models
        - src/pipeline/objects
        - src/pipeline/perception
        - src/pipeline/planning
        - src/pipeline/sim
        - src/pipeline/stages/__init__.py
        - src/pipeline/stages/command.py
        - src/pipeline/stages/robot_evaluate.py
        - src/pipeline/__init__.py
        - src/pipeline/cli.py
        - src/pipeline/config.py
        - src/pipeline/console.py
        - src/pipeline/constants.py
        - src/pipeline/errors.py
        - src/pipeline/allocator.py
        - src/pipeline/executor.py
        - src/pipeline/run_names.py
        - src/pipeline/tracking.py
        - src/pipeline/types.py
      params:
        - objects
        - robot
        - recording
        - cell_planning
        - robot_cell
        - scanner
        - mpc
      outs:
        - data/robot/eval/${item}
        - reports/runs/robot-${item}.parquet
        - reports/shapes/robot-${item}
        - reports/timings/robot-evaluate-${item}.json:
            cache: false
        - reports/metrics/robot-${item}.json:
            cache: false
      metrics:
        - reports/headline/robot-${item}:
            cache: false
      plots:
        - reports/curves/robot-${item}.csv:
            cache: false

  report:
    cmd: >-
      grind report --params params.yaml --reports-dir reports --clouds-dir data/clouds
      --out reports/report.html --markdown reports/report.md --figures-dir reports/figures
    deps:
      - reports/metrics
      - reports/metrics/planners.json
      - reports/curves
      - reports/runs
      - reports/mbrl
      - reports/shapes
      - reports/first_actions
      - reports/timings
      - reports/robot
      - reports/sac
      - reports/directreg
      - data/clouds
      - src/pipeline/algorithms
      - src/pipeline/geometry
      - src/pipeline/io
      - src/pipeline/models
      - src/pipeline/objects
      - src/pipeline/planning
      - src/pipeline/report
      - src/pipeline/sim
      - src/pipeline/viz
      - src/pipeline/stages/__init__.py
      - src/pipeline/stages/command.py
      - src/pipeline/stages/report.py
      - src/pipeline/__init__.py
      - src/pipeline/cli.py
      - src/pipeline/config.py
      - src/pipeline/console.py
      - src/pipeline/constants.py
      - src/pipeline/errors.py
      - src/pipeline/allocator.py
      - src/pipeline/executor.py
      - src/pipeline/run_names.py
      - src/pipeline/types.py
    params:
      - evaluate
      - generalize
      - mbrl
      - robot
      - directreg
    outs:
      - reports/report.html:
          cache: false
      - reports/report.md:
          cache: false
      - reports/figures:
          cache: false

# How `dvc plots show` draws the curves: shape error against step, one line per method and
# object; the learning curves against episode, one line per seed and alpha (or input set).
plots:
  - task-A:
      title: Object A, simulation (mean over runs)
      x: step
      y:
        reports/curves/A.csv: [Random, Geometric, Proposed, Proposed-GT, reference_line]
        reports/curves/baselines-A.csv: [DirectReg-S, DirectReg-M, MFRL-SAC]
      x_label: step
      y_label: shape error (Chamfer, mm^2)
  - task-B:
      title: Object B, simulation, CSDM from A (mean over runs)
      x: step
      y:
        reports/curves/B.csv: [Random, Geometric, Proposed, Proposed-GT, reference_line]
        reports/curves/baselines-B.csv: [DirectReg-A]
      x_label: step
      y_label: shape error (Chamfer, mm^2)
  - task-C:
      title: Object C, simulation, CSDM from A (mean over runs)
      x: step
      y:
        reports/curves/C.csv: [Random, Geometric, Proposed, Proposed-GT, reference_line]
        reports/curves/baselines-C.csv: [DirectReg-A]
      x_label: step
      y_label: shape error (Chamfer, mm^2)
  - robot-A:
      title: Object A, virtual robot cell (mean over runs)
      x: step
      y:
        reports/curves/robot-A.csv: [Random, Geometric, Proposed, Proposed-2in, reference_line]
      x_label: step
      y_label: shape error on the scans (Chamfer, mm^2)
  - reports/mbrl:
      title: MBRL learning curves (simulation, one line per seed and alpha)
      x: episode
      y: shape_error
      x_label: episode
      y_label: shape error after T steps (mm^2)
  - reports/robot/mbrl:
      title: Robot MBRL learning curves (one line per input set and seed)
      x: episode
      y: shape_error
      x_label: episode
      y_label: shape error after T steps, on the scans (mm^2)
