"""Measuring agents against the classical controllers: ``cmg-gym compare`` (REPORT.md),
``cmg-gym benchmark`` (BENCHMARK.md and its figures) and statistics across seeds.

Modules: :mod:`~training.evaluation.compare`, :mod:`~training.evaluation.benchmark` (the
runner), :mod:`~training.evaluation.results` (what the runner, report and plots share),
:mod:`~training.evaluation.report` (the text), :mod:`~training.evaluation.plots` (the
figures), :mod:`~training.evaluation.stats` (interquartile means, bootstrap intervals).
"""
