"""Toolchain validation (``scmil validate``): FMUs against independent references and more.

It runs FMUs and scenarios, so it lives in ``harness`` (``reports`` never simulates); it renders
through ``reports.html`` / ``reports.junit``.
"""
