"""Planning: the MPC cost over CSAM rollouts, and optimizers that minimise it."""
