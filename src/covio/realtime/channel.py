"""Tear-free weight transfer between processes: a versioned double buffer in shared memory.

One writer (the learner process) publishes a state dict; any number of readers (the predictor)
copy the latest complete version without ever waiting for the writer and without locks.

Layout of the shared block (all little-endian, 64-byte aligned)::

    header  8 × int64: [MAGIC, begun, published, n_values, 0, 0, 0, 0]
    slot 0  n_values × float32
    slot 1  n_values × float32

Version ``k`` lives in slot ``k % 2``. Version 0 is written by the creator.

* Writer, version ``k = published + 1``: store ``begun = k``, fill slot ``k % 2``, store
  ``published = k``.
* Reader: load ``p = published``, copy (a range of) slot ``p % 2``, load ``b = begun``. Slot
  ``p % 2`` is next overwritten by version ``p + 2``, whose writer stores ``begun = p + 2``
  *before* it touches the slot; so ``b < p + 2`` proves the copy untorn. Otherwise retry.

Because the writer alternates slots, a reader is only sent back when *two* publications start
during its copy, so it never starves while a single publication is in progress.

Assumptions, stated rather than hidden: aligned 8-byte loads and stores are atomic, stores
become visible to other processes in program order and loads are not reordered with earlier
loads (x86-64 TSO; CPython executes every step in order). On weakly ordered CPUs the same
protocol holds in practice because every step crosses C calls with full barriers (mmap slice
assignment, NumPy copies), but it is not proven there; ``read(verify=True)`` with a writer
that publishes ``checksums=True`` detects any torn copy regardless.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np
import torch
from torch import Tensor

__all__ = ["ChannelSpec", "TornReadError", "WeightChannel", "WeightLayout"]

_MAGIC = 0x0C0710_5EA1_0001
_HEADER_INTS = 8
_HEADER_BYTES = _HEADER_INTS * 8
_BEGUN, _PUBLISHED, _NVALUES, _CRC0, _CRC1 = 1, 2, 3, 4, 5
_ALIGN = 64


class TornReadError(RuntimeError):
    """A reader gave up after too many retries (the writer publishes faster than it copies)."""


@dataclass(frozen=True)
class WeightLayout:
    """Where each floating-point tensor of a state dict lives in a flat float32 vector.

    Attributes:
        names: state-dict keys in order (a module's keys stay contiguous, as in ``state_dict``).
        shapes: their shapes.
        offsets: start of each tensor in the flat vector (elements, not bytes).
        size: total number of float32 values.
    """

    names: tuple[str, ...]
    shapes: tuple[tuple[int, ...], ...]
    offsets: tuple[int, ...]
    size: int

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Tensor]) -> WeightLayout:
        """The layout of every floating-point tensor of ``state`` (integer buffers such as
        ``num_batches_tracked`` carry no learned value and are left out)."""
        names: list[str] = []
        shapes: list[tuple[int, ...]] = []
        offsets: list[int] = []
        size = 0
        for name, tensor in state.items():
            if not tensor.is_floating_point():
                continue
            names.append(name)
            shapes.append(tuple(int(s) for s in tensor.shape))
            offsets.append(size)
            size += int(tensor.numel())
        if not names:
            raise ValueError("state dict has no floating-point tensor to transfer")
        return cls(tuple(names), tuple(shapes), tuple(offsets), size)

    def __len__(self) -> int:
        return len(self.names)

    def entries(self) -> Iterator[tuple[str, tuple[int, ...], int, int]]:
        """``(name, shape, start, stop)`` for every tensor (element offsets)."""
        for name, shape, offset in zip(self.names, self.shapes, self.offsets, strict=True):
            yield name, shape, offset, offset + int(np.prod(shape, dtype=np.int64))

    def span(self, prefix: str = "") -> tuple[int, int]:
        """``(start, stop)`` element range covering every tensor whose name starts with
        ``prefix``; raises if there is none or they are not contiguous."""
        spans = [(a, b) for name, _, a, b in self.entries() if name.startswith(prefix)]
        if not spans:
            raise KeyError(f"no tensor named {prefix!r}... in the layout")
        start, stop = spans[0][0], spans[-1][1]
        if sum(b - a for a, b in spans) != stop - start:
            raise ValueError(f"tensors {prefix!r}... are not contiguous in the layout")
        return start, stop

    def unflatten(self, flat: np.ndarray, prefix: str = "", start: int = 0) -> dict[str, Tensor]:
        """Tensors (sharing memory with ``flat``) of the names starting with ``prefix``;
        ``flat[0]`` is element ``start`` of the full vector."""
        out: dict[str, Tensor] = {}
        for name, shape, a, b in self.entries():
            if name.startswith(prefix):
                out[name] = torch.from_numpy(flat[a - start : b - start]).view(shape)
        return out


@dataclass(frozen=True)
class ChannelSpec:
    """What another process needs to attach: the shared block's name and the layout."""

    name: str
    layout: WeightLayout


def _aligned(nbytes: int) -> int:
    return (nbytes + _ALIGN - 1) // _ALIGN * _ALIGN


class WeightChannel:
    """The double buffer (see the module docstring). Create it with :meth:`create` in the
    process that outlives the others (it owns and unlinks the block); attach elsewhere with
    :meth:`attach`. Exactly one process may publish at a time.
    """

    def __init__(self, shm: shared_memory.SharedMemory, layout: WeightLayout, owner: bool) -> None:
        self._shm = shm
        self.layout = layout
        self.owner = owner
        buf = shm.buf
        assert buf is not None
        self._header = np.ndarray((_HEADER_INTS,), dtype=np.int64, buffer=buf)
        self._slot_bytes = _aligned(layout.size * 4)
        self._slots = [
            np.ndarray(
                (layout.size,),
                dtype=np.float32,
                buffer=buf,
                offset=_HEADER_BYTES + i * self._slot_bytes,
            )
            for i in range(2)
        ]
        self.retries = 0  # reads that had to start over (diagnostics)

    # ------------------------------------------------------------------ life cycle
    @classmethod
    def create(cls, layout: WeightLayout, initial: Mapping[str, Tensor]) -> WeightChannel:
        """A new shared block holding ``initial`` as version 0."""
        size = _HEADER_BYTES + 2 * _aligned(layout.size * 4)
        shm = shared_memory.SharedMemory(create=True, size=size)
        channel = cls(shm, layout, owner=True)
        channel._header[:] = 0
        channel._header[_NVALUES] = layout.size
        channel._fill(0, initial, checksum=False)
        channel._header[_PUBLISHED] = 0
        channel._header[0] = _MAGIC
        return channel

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Tensor]) -> WeightChannel:
        """:meth:`create` with the layout of ``state`` and ``state`` as version 0."""
        return cls.create(WeightLayout.from_state_dict(state), state)

    @classmethod
    def attach(cls, spec: ChannelSpec) -> WeightChannel:
        """Open a channel created in another process."""
        shm = shared_memory.SharedMemory(name=spec.name)
        channel = cls(shm, spec.layout, owner=False)
        if int(channel._header[0]) != _MAGIC or int(channel._header[_NVALUES]) != spec.layout.size:
            channel.close()
            raise ValueError(f"shared block {spec.name!r} is not a weight channel of this layout")
        return channel

    @property
    def spec(self) -> ChannelSpec:
        return ChannelSpec(self._shm.name, self.layout)

    def close(self) -> None:
        """Detach (and, in the creating process, unlink the block). Idempotent."""
        if self._shm is None:
            return
        del self._header, self._slots
        self._shm.close()
        if self.owner:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass
        self._shm = None  # type: ignore[assignment]

    def __enter__(self) -> WeightChannel:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writer
    @property
    def version(self) -> int:
        """The latest completely published version (a cheap load: poll it every frame)."""
        return int(self._header[_PUBLISHED])

    def _fill(self, version: int, state: Mapping[str, Tensor], checksum: bool) -> None:
        slot = self._slots[version % 2]
        target = torch.from_numpy(slot)
        for name, shape, a, b in self.layout.entries():
            try:
                tensor = state[name]
            except KeyError:
                raise KeyError(f"publish: state dict lacks {name!r}") from None
            if tuple(tensor.shape) != shape:
                raise ValueError(f"publish: {name!r} has shape {tuple(tensor.shape)}, not {shape}")
            target[a:b].copy_(tensor.detach().reshape(-1))
        self._header[_CRC0 + version % 2] = zlib.crc32(slot.data) if checksum else 0

    def publish(self, state: Mapping[str, Tensor], checksum: bool = False) -> int:
        """Write ``state`` (every tensor of the layout) as the next version and return it.

        ``checksum``: also store a CRC-32 of the slot, so readers with ``verify=True`` can prove
        their copy (costs about a millisecond per 4 MB).
        """
        version = self.version + 1
        self._header[_BEGUN] = version
        self._fill(version, state, checksum)
        self._header[_PUBLISHED] = version
        return version

    def publish_flat(self, values: np.ndarray, checksum: bool = False) -> int:
        """Publish a flat ``(size,)`` float32 vector in the layout's order."""
        values = np.asarray(values, dtype=np.float32).reshape(-1)
        if values.size != self.layout.size:
            raise ValueError(f"publish_flat: expected {self.layout.size} values, got {values.size}")
        version = self.version + 1
        self._header[_BEGUN] = version
        slot = self._slots[version % 2]
        slot[:] = values
        self._header[_CRC0 + version % 2] = zlib.crc32(slot.data) if checksum else 0
        self._header[_PUBLISHED] = version
        return version

    # ------------------------------------------------------------------ reader
    def read(
        self,
        prefix: str = "",
        out: np.ndarray | None = None,
        *,
        max_retries: int = 1000,
        verify: bool = False,
    ) -> tuple[int, np.ndarray]:
        """Copy the latest version's values of the tensors named ``prefix...``.

        Args:
            prefix: e.g. ``"pose_decoder."``; ``""`` reads everything.
            out: optional ``(n,)`` float32 buffer to copy into (no allocation).
            max_retries: give up with :class:`TornReadError` after this many restarts.
            verify: also check the slot's CRC-32 when the writer stored one (whole reads only).

        Returns:
            ``(version, values)``: the copy, float32 ``(n,)``, elements ``span(prefix)``.
        """
        start, stop = self.layout.span(prefix) if prefix else (0, self.layout.size)
        if out is None:
            out = np.empty(stop - start, dtype=np.float32)
        elif out.shape != (stop - start,) or out.dtype != np.float32:
            raise ValueError(
                f"out: expected float32 ({stop - start},), got {out.dtype} {out.shape}"
            )
        header = self._header
        for _ in range(max_retries + 1):
            version = int(header[_PUBLISHED])
            slot = version % 2
            crc = int(header[_CRC0 + slot])
            np.copyto(out, self._slots[slot][start:stop])
            if int(header[_BEGUN]) < version + 2:
                if verify and crc and (start, stop) == (0, self.layout.size):
                    if zlib.crc32(out.data) != crc:
                        self.retries += 1
                        continue
                return version, out
            self.retries += 1
        raise TornReadError(f"no untorn copy after {max_retries} retries")

    def read_state(self, prefix: str = "") -> tuple[int, dict[str, Tensor]]:
        """:meth:`read` as a state dict ``{name: tensor}`` (tensors own their copy)."""
        start, _ = self.layout.span(prefix) if prefix else (0, self.layout.size)
        version, flat = self.read(prefix)
        return version, self.layout.unflatten(flat, prefix, start)
