# The pipeline: prepare -> collect -> mbrl -> evaluate -> generalize -> report.
# Every stage is one `grind` command; paths live here and reach the code as arguments.
# `dvc repro` runs it on params.yaml; `dvc exp run -S key=value` changes one setting.
stages:
  prepare:
    cmd: grind prepare --params params.yaml --out-dir data/clouds --timing reports/timings/prepare.json
    deps:
      - data/objects
      - src/pipeline/stages/prepare.py
      - src/pipeline/objects
      - src/pipeline/io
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
      - src/pipeline/stages/collect.py
      - src/pipeline/algorithms/mbrl.py
      - src/pipeline/sim
      - src/pipeline/geometry
    params:
      - collect
      - sim
    outs:
      - data/collect/seed${item.seed}.parquet
      - reports/timings/collect-seed${item.seed}.json:
          cache: false

  mbrl:
    matrix:
      seed: ${mbrl.seeds}
      alpha: ${mbrl.alphas}
    cmd: >-
      grind mbrl --params params.yaml --clouds-dir data/clouds
      --data data/collect/seed${item.seed}.parquet --seed ${item.seed} --alpha ${item.alpha}
      --out-dir models/csdm/${collect.object}/seed${item.seed}-alpha${item.alpha}
      --curve reports/mbrl/seed${item.seed}-alpha${item.alpha}.json
      --timing reports/timings/mbrl-seed${item.seed}-alpha${item.alpha}.json
    deps:
      - data/clouds
      - data/collect/seed${item.seed}.parquet
      - src/pipeline/stages/mbrl.py
      - src/pipeline/algorithms
      - src/pipeline/models
      - src/pipeline/planning
      - src/pipeline/geometry
      - src/pipeline/sim
    params:
      - collect.object
      - mbrl.n_episodes
      - mbrl.steps
      - mpc
      - csdm
      - sim
    outs:
      - models/csdm/${collect.object}/seed${item.seed}-alpha${item.alpha}
      - reports/timings/mbrl-seed${item.seed}-alpha${item.alpha}.json:
          cache: false
    metrics:
      - reports/mbrl/seed${item.seed}-alpha${item.alpha}.json:
          cache: false

  evaluate:
    cmd: >-
      grind evaluate --params params.yaml --clouds-dir data/clouds
      --models-dir models/csdm/${collect.object}
      --metrics-out reports/metrics/${evaluate.object}.json
      --curves-out reports/curves/${evaluate.object}.csv
      --runs-out reports/runs/${evaluate.object}.parquet
      --shapes-dir reports/shapes/${evaluate.object}
      --first-actions-out reports/first_actions/${evaluate.object}.csv
      --timing reports/timings/evaluate.json
    deps:
      - data/clouds
      - models/csdm/${collect.object}
      - src/pipeline/stages/evaluate.py
      - src/pipeline/algorithms
      - src/pipeline/models
      - src/pipeline/planning
      - src/pipeline/geometry
      - src/pipeline/sim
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
    metrics:
      - reports/metrics/${evaluate.object}.json:
          cache: false
    plots:
      - reports/curves/${evaluate.object}.csv:
          cache: false

  generalize:
    foreach: ${generalize.objects}
    do:
      cmd: >-
        grind generalize --params params.yaml --object ${item} --clouds-dir data/clouds
        --models-dir models/csdm/${collect.object}
        --metrics-dir reports/metrics --curves-dir reports/curves --runs-dir reports/runs
        --shapes-dir reports/shapes --timing reports/timings/generalize-${item}.json
      deps:
        - data/clouds
        - models/csdm/${collect.object}
        - src/pipeline/stages/generalize.py
        - src/pipeline/stages/evaluate.py
        - src/pipeline/algorithms
        - src/pipeline/models
        - src/pipeline/planning
        - src/pipeline/geometry
        - src/pipeline/sim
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
      metrics:
        - reports/metrics/${item}.json:
            cache: false
      plots:
        - reports/curves/${item}.csv:
            cache: false

  report:
    cmd: >-
      grind report --params params.yaml --reports-dir reports --clouds-dir data/clouds
      --out reports/report.html --markdown reports/report.md --figures-dir reports/figures
    deps:
      - reports/metrics
      - reports/curves
      - reports/runs
      - reports/mbrl
      - reports/shapes
      - reports/first_actions
      - reports/timings
      - data/clouds
      - src/pipeline/report
      - src/pipeline/stages/report.py
      - src/pipeline/viz
    params:
      - evaluate
      - generalize
      - mbrl
    outs:
      - reports/report.html:
          cache: false
      - reports/report.md:
          cache: false
      - reports/figures:
          cache: false

# How `dvc plots show` draws the curves: shape error against step, one line per method.
plots:
  - reports/curves:
      x: step
      y: [Random, Geometric, Proposed, Proposed-GT, reference_line]
      title: Shape error against step (mean over runs)
      x_label: step
      y_label: shape error (Chamfer, mm^2)
  - reports/mbrl:
      x: episode
      y: shape_error
      title: MBRL learning curves
