"""The process exit codes that more than one command shares.

``companion run`` exits 0 for a mission done, ``EXIT_ABORTED`` for one ended early by
a failsafe, 2 for a refused mission file and 1 for other errors; ``mission watch
--until-end`` exits with the same ``EXIT_ABORTED`` for a followed mission that
aborted, so that a script reads the two alike.
"""

from __future__ import annotations

from typing import Final

EXIT_ABORTED: Final = 4
"""A mission ended early by a failsafe (``mission=aborted``)."""
