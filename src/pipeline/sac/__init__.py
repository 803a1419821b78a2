"""MFRL-SAC: model-free Soft Actor-Critic on the grinding environment (paper, section VI-B).

* :mod:`~pipeline.sac.config`: the ``sac`` params section (no heavy imports: ``--help`` reads it).
* :mod:`~pipeline.sac.env`: the observation SAC learns from (probe heights above the target and
  the step index), the reward (decrease of the shape error, over-cuts priced as in the MPC
  cost) and the Gymnasium wrapper that puts both on :class:`~pipeline.sim.env.GrindingEnv`.
* :mod:`~pipeline.sac.train`: stable-baselines3's SAC on vectorised copies of that env.
* :mod:`~pipeline.sac.policy`: the trained actor in MLflow's pytorch flavour, loaded back as a
  :class:`~pipeline.algorithms.policies.Policy` for the evaluation.
"""
