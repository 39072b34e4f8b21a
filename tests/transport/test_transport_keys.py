"""Key expressions of one veer instance, and what zenoh's wildcards match."""

from __future__ import annotations

import pytest
import zenoh

from transport.errors import KeyExprError
from transport.keys import Keys


def test_every_key() -> None:
    k = Keys(name="arm1")
    assert k.root == "veer/arm1"
    assert k.joint_state == "veer/arm1/joint_state"
    assert k.joint_command == "veer/arm1/joint_command"
    assert k.obstacles == "veer/arm1/obstacles"
    assert k.obstacle_source("cam-2") == "veer/arm1/obstacles/cam-2"
    assert k.obstacles_wildcard == "veer/arm1/obstacles/**"
    assert k.source_control("cam-2") == "veer/arm1/obstacles/cam-2/control"
    assert k.servo == "veer/arm1/servo"
    assert k.goal == "veer/arm1/goal"
    assert k.config == "veer/arm1/config"
    assert k.telemetry == "veer/arm1/telemetry"
    assert k.plan == "veer/arm1/plan"
    assert k.alive("controller") == "veer/arm1/alive/controller"
    assert k.alive_wildcard == "veer/arm1/alive/*"
    assert k.sim_control == "veer/arm1/sim/control"


def test_prefix_may_have_several_chunks() -> None:
    assert Keys(name="a", prefix="lab/veer").joint_state == "lab/veer/a/joint_state"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$*", "a?", "a#", "**", "a b", "é", "a\n"])
@pytest.mark.parametrize("field", ["name", "source", "node"])
def test_bad_chunks_are_refused_naming_the_field(field: str, bad: str) -> None:
    with pytest.raises(KeyExprError) as info:
        if field == "name":
            Keys(name=bad)
        elif field == "source":
            Keys(name="a").obstacle_source(bad)
        else:
            Keys(name="a").alive(bad)
    assert info.value.field == field
    assert field in str(info.value) and "[A-Za-z0-9_-]" in str(info.value)


@pytest.mark.parametrize("bad", ["", "/veer", "veer/", "a//b", "v*", "v/**", 3])
def test_bad_prefix_is_refused(bad: object) -> None:
    with pytest.raises(KeyExprError) as info:
        Keys(name="a", prefix=bad)  # type: ignore[arg-type]
    assert info.value.field == "prefix"


def test_source_control_validates_source() -> None:
    with pytest.raises(KeyExprError, match="source"):
        Keys(name="a").source_control("x/y")


def test_source_of() -> None:
    k = Keys(name="a")
    assert k.source_of("veer/a/obstacles") is None
    assert k.source_of(k.obstacle_source("cam")) == "cam"
    for key in ["veer/a/obstacles/cam/control", "veer/b/obstacles/cam", "veer/a/obstaclesX", ""]:
        with pytest.raises(KeyExprError) as info:
            k.source_of(key)
        assert info.value.field == "key"


def test_node_of() -> None:
    k = Keys(name="a")
    assert k.node_of(k.alive("ui")) == "ui"
    with pytest.raises(KeyExprError):
        k.node_of("veer/a/alive/ui/x")


def test_zenoh_double_star_matches_the_bare_key_sources_and_control_keys() -> None:
    """Zenoh's ``**`` matches zero or more chunks: the bare key is included."""
    k = Keys(name="a")
    wildcard = zenoh.KeyExpr(k.obstacles_wildcard)
    assert wildcard.includes(k.obstacles)
    assert wildcard.includes(k.obstacle_source("cam"))
    assert wildcard.includes(k.source_control("cam"))
    assert not wildcard.intersects("veer/a/obstaclesX")
    alive = zenoh.KeyExpr(k.alive_wildcard)
    assert alive.includes(k.alive("n")) and not alive.intersects(k.root + "/alive/n/x")


def test_every_key_is_a_canonical_zenoh_key_expression() -> None:
    k = Keys(name="a-1_B", prefix="lab/veer")
    keys = [
        k.joint_state, k.joint_command, k.obstacles, k.obstacle_source("s"),
        k.obstacles_wildcard, k.source_control("s"), k.servo, k.goal, k.config,
        k.telemetry, k.plan, k.alive("n"), k.alive_wildcard, k.sim_control,
    ]  # fmt: skip
    for key in keys:
        assert str(zenoh.KeyExpr(key)) == key
