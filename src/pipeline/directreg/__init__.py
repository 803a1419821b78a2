"""DirectReg (paper, section VI-B): a transition model without a cutting model.

A point-cloud auto-encoder (:mod:`~pipeline.directreg.autoencoder`), a latent transition
network (:mod:`~pipeline.directreg.transition`), their training data from the simulator under
random actions (:mod:`~pipeline.directreg.dataset`, files in :mod:`~pipeline.directreg.storage`),
their training (:mod:`~pipeline.directreg.training`), and the MPC cost and policy that plan
with the decoded clouds (:mod:`~pipeline.directreg.evaluator`, :mod:`~pipeline.directreg.policy`).
Importing the package imports none of them (torch and MLflow load when used).
"""
