"""The base of every counter set in the project (parser, client, virtual board, fault injector)."""

from __future__ import annotations

from dataclasses import fields


class Counters:
    """Mixin for a dataclass of integer counters."""

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for ``info``, logs and recordings)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
