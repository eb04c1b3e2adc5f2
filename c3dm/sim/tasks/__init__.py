"""Task descriptions: simulator-neutral scene, seeded reset, oracle and success test.

``make_task(name, **options)`` builds one by name; ``TASKS`` lists the names. Unknown names and
bad options raise ``ValueError`` naming the valid values.
"""

from __future__ import annotations

from c3dm.sim.tasks.base import TASKS, Task, check_task, make_task

__all__ = ["TASKS", "Task", "check_task", "make_task"]
