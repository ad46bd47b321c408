"""Role codes of agents in the DNN transport (paper Section III).

=====  ===============  =====================================================================
code   name             who
=====  ===============  =====================================================================
0      boundary         vertices of the initial convex hull, V_B: leaders, hold p_i = a_i
1      core             the interior leader nearest the target centre
2      cooperative      followers, V_c: track Σ_j w_ij(t) r_j of their n + 1 mentors
3      uncooperative    V_u: clamped sources (paper Scenario 2) or agents under a fault
=====  ===============  =====================================================================

Role arrays are ``int8`` and index :data:`ROLE_NAMES`.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["ROLE_NAMES", "Role"]


class Role(IntEnum):
    """Role of an agent; the integer value is the code stored in role arrays."""

    BOUNDARY = 0
    CORE = 1
    COOPERATIVE = 2
    UNCOOPERATIVE = 3


ROLE_NAMES: tuple[str, ...] = tuple(role.name.lower() for role in Role)
