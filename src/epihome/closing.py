"""The ``with`` protocol of the objects that hold a resource until their ``close()`` (the
renderer of the room, a DDS participant, a log file, a recording)."""

from __future__ import annotations

from typing import Self


class Closing:
    """Mixin: ``with obj:`` closes ``obj`` when the block ends, however it ends (``close()``
    idempotent)."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
