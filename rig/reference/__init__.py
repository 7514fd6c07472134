"""Python reference implementations of the firmware's controllers and estimators.

Pure numpy/float code, written from spec/controllers.md independently of
the C, and run back to back with it (tests/test_back_to_back.py): the same
input sequence through both, outputs compared step by step.
"""
