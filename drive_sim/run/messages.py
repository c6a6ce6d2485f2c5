"""The messages of a drive (the recording's text log), typed where they are made.

A ``Message`` carries its level (Rerun's TextLog levels) and, for a condition that can
repeat frame after frame (the gated ``paper_dlt`` says ``high_residual`` on most
frames of the default drive), a ``key`` naming the condition. ``Repeats`` turns the
per-frame messages into a log worth reading: a keyed condition is logged when it
starts and when it stops, and counted in between (the recorder logs the counts as
the time series ``metrics/repeats/KEY``), instead of one line per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

LEVELS = ("INFO", "WARN", "ERROR")


@dataclass(frozen=True)
class Message:
    """One message of one frame.

    level : "INFO" | "WARN" | "ERROR"
    text : what happened, one line
    key : a name for a condition that may repeat every frame ("paper_dlt/high_residual"),
        or None for a one-off message (each one is logged)
    """

    level: str
    text: str
    key: str | None = None

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"unknown message level {self.level!r} (have {', '.join(LEVELS)})")

    @classmethod
    def info(cls, text: str, key: str | None = None) -> "Message":
        return cls("INFO", text, key)

    @classmethod
    def warn(cls, text: str, key: str | None = None) -> "Message":
        return cls("WARN", text, key)

    def __str__(self) -> str:
        return self.text


@dataclass
class _Run:
    first_frame: int
    frames: int = 0


@dataclass
class Repeats:
    """Start / stop logging and counting of keyed messages, frame by frame."""

    _open: dict[str, _Run] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)  # key -> frames with it so far

    def frame(self, index: int, messages) -> list[Message]:
        """The messages to log for frame ``index``: every unkeyed one, the first of each
        keyed condition that starts here, and an INFO line for each that stopped."""
        out = [m for m in messages if m.key is None]
        seen: dict[str, Message] = {}
        for m in messages:
            if m.key is not None:
                seen.setdefault(m.key, m)
        for key, m in seen.items():
            if key not in self._open:
                self._open[key] = _Run(first_frame=index)
                out.append(Message(m.level, f"{m.text} [starts; counted in metrics/repeats/{key}]", key))
            self._open[key].frames += 1
            self.counts[key] = self.counts.get(key, 0) + 1
        for key in [k for k in self._open if k not in seen]:
            out.append(Message.info(self._ended(key, "stopped", index - 1), key))
        return out

    def finish(self, last_index: int) -> list[Message]:
        """INFO lines for the conditions still on at the end of the drive."""
        return [Message.info(self._ended(key, "still on at the end", last_index), key) for key in list(self._open)]

    def _ended(self, key: str, how: str, last_index: int) -> str:
        run = self._open.pop(key)
        return f"{key} {how}: {run.frames} frames, {run.first_frame}-{last_index}"
