# @package _global_
# PE-PSO's inertia weight w and its damping w_damp tuned by Optuna (hydra-optuna-sweeper, the
# `optuna` extra), minimising the run's monitored metric (`monitor`, default test/esa_score):
#   pepso sweep experiment=optuna_omega                      # 20 trials, one after another
#   pepso sweep experiment=optuna_omega hydra.sweeper.n_trials=50 hydra.sweeper.n_jobs=2
# Each trial is a run folder under the sweep directory; optimization_results.yaml holds the best.
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe
hydra:
  mode: MULTIRUN
  sweeper:
    direction: minimize
    study_name: pepso_omega
    n_trials: 20
    n_jobs: 1
    sampler:
      seed: ${seed}
    params:
      pso.omega: interval(0.05, 0.9)
      # (0.2, 1.0]: 1.0 = no damping; Optuna samples floats from the closed range, 0.2 included.
      pso.omega_damp: interval(0.2, 1.0)
