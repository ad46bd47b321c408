"""The action map: per-agent actions in [-1, 1]^n to desired positions, and back.

Every mode is ``desired = base + a · scale``:

==========  =================================  ================================
mode        base                               scale
==========  =================================  ================================
offset      the agent's own position r_i       ``ActionConfig.max_offset`` (m)
residual    the DNN reference r_{i,d}          ``ActionConfig.max_offset`` (m)
absolute    the zone centre                    the workspace scale L (m)
==========  =================================  ================================

so the DNN transport is ``a = (r_{i,d} − base) / scale`` in any mode (zero in residual mode),
and a scripted policy commands positions through :meth:`ActionMap.actions` without knowing
the mode.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from swarm_cover_env.config import ActionConfig
from swarm_cover_env.core.kernels import actions_for_kernel, command_kernel

__all__ = ["ActionMap"]


@dataclass(frozen=True)
class ActionMap:
    """The affine map between actions and desired positions of one episode of B swarms.

    Arrays are ``(B, N, n)``.

    Attributes
    ----------
    config
        Mode and offset scale.
    zone_center
        ``(B, n)`` centres of the target zones (m).
    workspace_scale
        ``(B,)`` L: the largest initial distance to the zone centre (m), the scale of absolute
        actions.
    """

    config: ActionConfig
    zone_center: np.ndarray
    workspace_scale: np.ndarray

    @property
    def scale(self) -> np.ndarray | float:
        """Metres per unit of action (``(B, 1, 1)`` in absolute mode)."""
        if self.config.mode == "absolute":
            return np.asarray(self.workspace_scale, dtype=np.float64)[:, None, None]
        return self.config.max_offset

    @cached_property
    def swarm_scales(self) -> np.ndarray:
        """``(B,)`` metres per unit of action of each swarm (:attr:`scale` per swarm)."""
        return np.ascontiguousarray(
            np.broadcast_to(np.asarray(self.scale, dtype=np.float64).reshape(-1), self.n_swarms)
        )

    @property
    def n_swarms(self) -> int:
        """B, the number of swarms."""
        return len(self.workspace_scale)

    @property
    def uses_positions(self) -> bool:
        """Whether :meth:`base` reads the agents' positions (offset mode only)."""
        return self.config.mode == "offset"

    def base(self, positions: np.ndarray | None, reference: np.ndarray) -> np.ndarray:
        """``(B, N, n)`` point that the zero action commands, from positions and reference.

        ``positions`` may be None unless :attr:`uses_positions`.

        Raises
        ------
        ValueError
            If offset mode is given no positions.
        """
        if self.config.mode == "offset":
            if positions is None:
                raise ValueError("offset actions need the agents' positions, got None")
            return positions
        if self.config.mode == "residual":
            return reference
        return np.broadcast_to(np.asarray(self.zone_center)[:, None, :], positions.shape)

    def desired(
        self, actions: np.ndarray, positions: np.ndarray | None, reference: np.ndarray
    ) -> np.ndarray:
        """``(B, N, n)`` desired positions ``base + a · scale`` for actions in [-1, 1]."""
        return self.base(positions, reference) + actions * self.scale

    def actions(
        self, desired: np.ndarray, positions: np.ndarray | None, reference: np.ndarray
    ) -> np.ndarray:
        """``(B, N, n)`` float32 actions commanding ``desired``, clipped to [-1, 1].

        A desired position farther than the mode allows is approached along its direction
        component-wise (the clip).
        """
        kernel = actions_for_kernel()
        base = self.base(positions, reference)
        _check_shapes(desired=desired, base=base, swarms=self.n_swarms)
        if kernel is None or not _float64(desired, base):
            # (other dtypes promote as numpy promotes them: the compiled pass is float64's)
            raw = (desired - base) / self.scale
            return np.clip(raw, -1.0, 1.0).astype(np.float32)
        out = np.empty(desired.shape, dtype=np.float32)
        kernel(desired, base, self.swarm_scales, out)
        return out

    def command(
        self,
        actions: np.ndarray,
        controlled: np.ndarray,
        positions: np.ndarray | None,
        reference: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """A step's actions ``(B, N, n)`` to desired positions ``(B, N, 3)``.

        Actions of agents not ``controlled`` ``(B, N)`` are zeroed (the first array returned);
        those agents keep the ``(B, N, 3)`` reference, the others go to :meth:`desired`, with
        the reference's components past n (the altitude of planar missions).
        """
        kernel = command_kernel()
        n = actions.shape[-1]
        planar = reference[..., :n]
        base = self.base(positions, planar)
        _check_shapes(actions=actions, base=base, reference=planar, swarms=self.n_swarms)
        if np.shape(controlled) != actions.shape[:2]:
            raise ValueError(
                f"controlled must have shape {actions.shape[:2]}, got {np.shape(controlled)}"
            )
        if kernel is None or not _float64(actions, base, reference):
            # (other dtypes promote as numpy promotes them: the compiled pass is float64's)
            masked = np.where(controlled[..., None], actions, 0.0)
            desired = reference.copy()
            commanded = base + masked * self.scale
            desired[..., :n] = np.where(controlled[..., None], commanded, planar)
            return masked, desired
        masked, desired = np.empty(actions.shape), np.empty(reference.shape)
        kernel(
            actions,
            np.asarray(controlled, dtype=bool),
            base,
            self.swarm_scales,
            reference,
            masked,
            desired,
        )
        return masked, desired


def _check_shapes(swarms: int, **arrays: np.ndarray) -> None:
    # the compiled passes index without bounds checks: every array (B, N, n), B the map's
    shapes = {name: np.shape(a) for name, a in arrays.items()}
    first = next(iter(shapes.values()))
    if len(first) != 3 or first[0] != swarms or any(v != first for v in shapes.values()):
        raise ValueError(f"expected ({swarms}, N, n) arrays of one shape, got {shapes}")


def _float64(*arrays: np.ndarray) -> bool:
    return all(isinstance(a, np.ndarray) and a.dtype == np.float64 for a in arrays)
