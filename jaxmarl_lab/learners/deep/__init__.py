"""Deep learners (flax and optax), and the adapter that trains the package's envs with brax."""
