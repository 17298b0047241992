"""hibridge.evaluation: the offline protocol's building blocks (paper Sec. 5.3-5.5).

* :mod:`~hibridge.evaluation.splits` - stratified (conversation-grouped or turn) folds over all
  decision points, and the 80/20 train/validation split inside a fold.
* :mod:`~hibridge.evaluation.metrics` - Hit@k, per-head accuracy, ECE/Brier/NLL, reliability
  curves, gate metrics and the end-to-end score.
* :mod:`~hibridge.evaluation.statistics` - Welch / Mann-Whitney with Shapiro-Wilk and Levene
  checks, Benjamini-Hochberg, Table-1 stars, the 2x3 ANOVA or Scheirer-Ray-Hare, post hoc tests.
* :mod:`~hibridge.evaluation.results` - ``results.json``, ``folds.csv``, ``predictions.npz`` and
  per-(fold, model) checkpoints for resumable runs.
* :mod:`~hibridge.evaluation.report` - ``report.md``, ``table.tex`` and the plots.
* :mod:`~hibridge.evaluation.names` - model / metric names shared by all of the above.

Submodules are imported on demand (statsmodels and matplotlib are slow to import).
"""
