"""Validation tools run from the repository (not installed): the Basilisk cross-check
(``python -m validation.basilisk_crosscheck``, run in CI by ``tests/test_basilisk.py``)
and the integration-accuracy table (``python -m validation.accuracy``)."""
