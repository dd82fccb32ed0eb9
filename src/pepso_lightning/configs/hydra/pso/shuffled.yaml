# The control matched to the swarm: the slack a recorded PE-PSO run used (its pso_history.pt), epoch by
# epoch, dealt to the batches in a new seeded order (ShuffledSwarmSlackCallback). Give the history:
# pso=shuffled pso.history=runs/<pe-pso run>/logs/pso_history.pt
_target_: pepso_lightning.callbacks.shuffled_swarm.ShuffledSwarmSlackCallback
history: ???
slack_key: pso_slack
particle_key: pso_particle
seed: null
