"""hibridge.data.importers: SPRING and AMI into the canonical conversation table.

Each importer can fill an ``ImportSummary`` (pass ``summary=ImportSummary()``) with the count of
every annotation it dropped, mapped away or changed, so the CLI can print one summary line
instead of anything being lost silently."""

from __future__ import annotations

from dataclasses import dataclass, field

#: Timings are written rounded to this many decimals (microseconds): estimated timings are
#: sums of floats, and 14.399999999999999 is noise, not information.
TIME_DECIMALS = 6


@dataclass
class ImportSummary:
    """What an importer did not carry over unchanged: ``reason -> count``."""

    counts: dict[str, int] = field(default_factory=dict)

    def add(self, reason: str, n: int = 1) -> None:
        if n:
            self.counts[reason] = self.counts.get(reason, 0) + n

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def line(self) -> str:
        """One human-readable line, e.g. ``dropped or changed: 3 acts of type stl, ...``."""
        if not self.counts:
            return "nothing dropped or unmapped"
        return "dropped or unmapped: " + "; ".join(
            f"{n} {reason}" for reason, n in sorted(self.counts.items(), key=lambda t: -t[1]))

    def to_dict(self) -> dict[str, int]:
        return dict(self.counts)


def round_time(x: float) -> float:
    """A time in seconds rounded to ``TIME_DECIMALS``."""
    return round(float(x), TIME_DECIMALS)
