"""The experiment coordinator: a JSON REST API over SQLite that expands sweeps into runs,
dispatches them to worker processes and survives their faults and its own.

Torch-free by contract (``tests/service`` asserts it): the service validates specs with
:mod:`c3dm.spec` and runs them as ``python -m workers.cli`` subprocesses.
"""
