"""A small tf2 buffer for reading bags: transforms from ``/tf`` and ``/tf_static`` looked up by frame and time.

tf2 keeps a tree (each child frame has one parent). A lookup of ``T_target_source`` at time t walks both frames up
to their common ancestor and chains the edges: ``T_target_source = inv(T_root_target) @ T_root_source``. A static
edge holds at every time; a dynamic edge uses the sample nearest to t, refused when it is more than ``tolerance``
ns away (tf2 interpolates; we take the nearest sample and bound its age, which a robot standing still for a
calibration picture makes exact).
"""

from __future__ import annotations

import bisect
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robots.frames import inv_T
from robots.ros._messages import T_from_transform, stamp_ns

__all__ = ["TfBuffer"]


class TfBuffer:
    """Transforms of a recording, by child frame (stateful: fed message by message with :meth:`add`)."""

    def __init__(self) -> None:
        self._parent: dict[str, str] = {}
        self._static: dict[str, NDArray[np.float64]] = {}
        self._stamps: dict[str, list[int]] = {}
        self._poses: dict[str, list[NDArray[np.float64]]] = {}

    def add(self, tf_message: Any, static: bool) -> None:
        """Add every ``TransformStamped`` of a ``tf2_msgs/TFMessage`` (``static``: from ``/tf_static``)."""
        for ts in tf_message.transforms:
            parent, child = ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/")
            old = self._parent.setdefault(child, parent)
            if old != parent:
                raise ValueError(f"frame {child!r} has two parents in the bag: {old!r} and {parent!r}")
            T = T_from_transform(ts)
            if static:
                self._static[child] = T
                continue
            t = stamp_ns(ts.header)
            stamps = self._stamps.setdefault(child, [])
            poses = self._poses.setdefault(child, [])
            k = bisect.bisect_right(stamps, t)
            stamps.insert(k, t)
            poses.insert(k, T)

    @property
    def frames(self) -> set[str]:
        return set(self._parent) | set(self._parent.values())

    def _edge(self, child: str, t: int, tolerance: int) -> NDArray[np.float64]:
        if child in self._static:
            return self._static[child]
        stamps = self._stamps[child]
        k = bisect.bisect_left(stamps, t)
        best = min((i for i in (k - 1, k) if 0 <= i < len(stamps)), key=lambda i: abs(stamps[i] - t))
        if abs(stamps[best] - t) > tolerance:
            raise ValueError(f"no transform {self._parent[child]!r} -> {child!r} within {tolerance * 1e-9:.3f} s of "
                             f"t = {t * 1e-9:.3f} s (nearest {abs(stamps[best] - t) * 1e-9:.3f} s away)")  # fmt: skip
        return self._poses[child][best]

    def _to_root(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._parent:
            chain.append(self._parent[chain[-1]])
            if len(chain) > 1000:
                raise ValueError(f"the tf tree has a loop through {frame!r}")
        return chain

    def lookup(self, target: str, source: str, t: int, tolerance: int = 50_000_000) -> NDArray[np.float64]:
        """``T_target_source`` (4, 4) at time ``t`` ns (edges within ``tolerance`` ns); ``ValueError`` when a frame is
        unknown, the two are not connected, or a dynamic edge has no sample near ``t``."""
        for f in (target, source):
            if f not in self.frames:
                raise ValueError(f"frame {f!r} is not in the bag's tf (it has {sorted(self.frames)})")
        up_t, up_s = self._to_root(target), self._to_root(source)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            raise ValueError(f"frames {target!r} and {source!r} are not connected in the bag's tf tree")

        def root_T(chain: list[str]) -> NDArray[np.float64]:
            T = np.eye(4)
            for child in chain[: chain.index(common)]:
                T = self._edge(child, t, tolerance) @ T  # T_parent_child @ T_child_frame
            return T

        return inv_T(root_T(up_t)) @ root_T(up_s)
