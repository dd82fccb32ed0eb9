# The random-slack control: every training sample gets a slack drawn uniformly in [lower, upper]
# at every step (RandomSlackCallback), the same batch contract as PE-PSO without a swarm.
_target_: pepso_lightning.callbacks.random_slack.RandomSlackCallback
lower: -20.0
upper: 20.0
slack_key: pso_slack
seed: null
