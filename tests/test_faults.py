"""Fault specs: parsing and validation that never truncates or guesses."""

from __future__ import annotations

import pytest

from swarm_cover_env.core.faults import FaultSpec, parse_fault_spec


@pytest.mark.parametrize(
    "agents,error,message",
    [
        ((8.7,), TypeError, r"agents\[0\] must be an integer index, got 8.7"),
        ("89", TypeError, "must be a sequence of agent indices, got str"),
        ((True,), TypeError, r"agents\[0\] must be an integer index, got True"),
        ((-1,), ValueError, "negative"),
        (5, TypeError, "sequence"),
    ],
)
def test_agents_are_validated_not_coerced(agents, error, message):
    with pytest.raises(error, match=message):
        FaultSpec(agents=agents)


def test_counts_fractions_and_text():
    assert FaultSpec(agents=[3, 5]).agents == (3, 5)
    for bad in (2.5, True, -1):
        with pytest.raises(ValueError, match="count"):
            FaultSpec(count=bad)
    spec = parse_fault_spec("drift:0.25@3:unknown")
    assert (spec.mode, spec.fraction, spec.onset, spec.awareness) == ("drift", 0.25, 3.0, "unknown")
    with pytest.raises(ValueError, match="mode:count"):
        parse_fault_spec("drift")
    with pytest.raises(TypeError, match="FaultSpec, dict or str"):
        parse_fault_spec(3)
