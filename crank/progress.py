"""Progress lines for long work, on stderr so that stdout stays clean for results.

The implementation is `orchestrator.console.Progress`, shared with `python -m orchestrator`.
"""

from orchestrator.console import Progress

__all__ = ["Progress"]
