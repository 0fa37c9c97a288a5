"""How much of a large check the readable outputs list (the ``certify check`` table, the report page).

A family of thousands of subsystems has thousands of conditions: above :data:`MAX_TABLE_ROWS`
the table and the page summarise per condition kind and list only the conditions not proved
or passed; ``--json`` and ``result.json`` always have every condition.
"""

from __future__ import annotations

__all__ = ["MAX_TABLE_ROWS"]

#: above this many conditions the table lists only the conditions that are not proved or
#: passed, after a summary per kind
MAX_TABLE_ROWS = 200
