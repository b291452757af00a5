"""Tooling shared by the tests and the benchmarks, kept out of the installed package:
``tests.support.browser`` drives the course site and the explorer app in headless Chromium.
Imported from the repository root (pytest's ``pythonpath = ["."]``, ``python -m benchmarks``)."""
