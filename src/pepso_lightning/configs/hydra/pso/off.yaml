# The conventional method: no PSO callback.
