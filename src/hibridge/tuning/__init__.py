"""Hyperparameter optimisation with Optuna (paper Sec. 5.3 "Hyperparameter Optimisation").

The paper ran 75 Optuna trials per model and kept the configuration with the best average
validation accuracy over 10-fold cross-validation. Here one trial = one configuration scored
with the evaluation protocol's own per-fold training (:mod:`hibridge.evaluation.protocol`: a
stratified fold split, an 80/20 train/validation split inside each fold for early stopping, a
``Standardizer`` fitted on the fold's training rows only), scored on the fold's held-out part:
Hit@1 over the 10 joint classes for behaviour models (the paper's "validation accuracy"),
balanced accuracy for the speak gate. After each fold the running mean is reported to Optuna
(``trial.report``) and a ``MedianPruner`` may stop an unpromising trial. The sampler is TPE with
a seed, so a single-process study is reproducible (same seed, same trials, same values).

One module a concern: ``spaces`` (search spaces), ``settings`` (what defines a study, its
storage), ``studies`` (the objective and the studies) and ``outputs`` (the files a study
writes); every public name is importable from ``hibridge.tuning``. The search-space table
is in ``hibridge.tuning.spaces``, the storage options in ``hibridge.tuning.settings``.
"""

from hibridge.tuning.outputs import best_text, check_out, trials_csv, trials_path, write_outputs
from hibridge.tuning.settings import (
    PAPER_FOLDS,
    PAPER_TRIALS,
    TuneSettings,
    base_params,
    check_storage,
    default_study_name,
    is_parallel,
    open_storage,
)
from hibridge.tuning.spaces import (
    SEARCH_SPACES,
    TUNABLE_MODELS,
    check_model,
    searched_keys,
    section_of,
    suggest_params,
    to_model_params,
)
from hibridge.tuning.studies import (
    FOLDS_TASK,
    TRAINING_TASK,
    TrialRow,
    TuneResult,
    TuningData,
    fold_score,
    make_objective,
    make_pruner,
    make_sampler,
    metric_key,
    metric_name,
    run_study,
    tuning_data,
)

__all__ = [
    "FOLDS_TASK", "PAPER_FOLDS", "PAPER_TRIALS", "SEARCH_SPACES", "TRAINING_TASK",
    "TUNABLE_MODELS", "TrialRow", "TuneResult",
    "TuneSettings", "TuningData", "base_params", "best_text", "check_model", "check_out",
    "check_storage",
    "default_study_name", "fold_score", "is_parallel", "make_objective", "make_pruner",
    "make_sampler", "metric_key", "metric_name", "open_storage", "run_study",
    "searched_keys", "section_of",
    "suggest_params", "to_model_params", "trials_csv", "trials_path", "tuning_data",
    "write_outputs",
]
