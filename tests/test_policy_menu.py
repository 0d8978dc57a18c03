"""The Policy panel's two-level menu: a variant, then its seed (or a training run)."""

from __future__ import annotations

import pytest

from lab.learning.manifest import SNAPSHOTS_GROUP, menu_position, policy_menu, snapshot_name


def test_seeds_group_under_their_variant_and_snapshots_under_one_entry():
    snaps = [snapshot_name("student_ours_s0"), snapshot_name("teacher_push_s0")]
    names = ["stand", "ours", "ours_s2", "ours_s1", "teacher", "teacher_smooth", "ours_calm",
             "no_wrench_s3", *snaps]  # fmt: skip
    menu = policy_menu(names)
    assert list(menu) == ["stand", "ours", "teacher", "teacher_smooth", "ours_calm",
                          "no_wrench", SNAPSHOTS_GROUP]  # fmt: skip
    assert menu["ours"] == {"0": "ours", "1": "ours_s1", "2": "ours_s2"}  # seeds in order
    assert menu["no_wrench"] == {"3": "no_wrench_s3"}  # a seed without its seed 0
    assert menu["teacher_smooth"] == {"0": "teacher_smooth"}  # "_smooth" is not a seed
    assert menu[SNAPSHOTS_GROUP]["teacher_push_s0"] == snapshot_name("teacher_push_s0")
    assert menu_position(menu, "ours_s2") == ("ours", "2")
    assert menu_position(menu, snapshot_name("student_ours_s0")) == (
        SNAPSHOTS_GROUP, "student_ours_s0")  # fmt: skip
    with pytest.raises(KeyError, match="'absent' is not in the policy menu"):
        menu_position(menu, "absent")
    # every name is reachable, once
    reached = [n for items in menu.values() for n in items.values()]
    assert sorted(reached) == sorted(names)


@pytest.mark.slow
def test_the_panel_switches_by_variant_and_seed_keeping_the_seed_where_it_can():
    """Picking a variant runs the running policy's seed of it where it has one (else its
    first); picking a seed runs that seed; the dropdowns follow, and a pick that lands
    on the running policy does not restart it."""
    from lab.app.viewer import LabViewer, ViewerConfig
    from lab.recording.reconstruct import free_port

    v = LabViewer(ViewerConfig(host="127.0.0.1", port=free_port(), policy="stand"))
    pp = v.policy_panel

    def drain() -> None:
        while not v.commands.empty():
            v.commands.get()()

    try:
        pp.variant.value = "no_wrench"
        drain()
        assert v.sim.policy_name == "no_wrench"
        assert pp.seed.options == tuple(pp.menu["no_wrench"]) and "2" in pp.seed.options
        pp.seed.value = "2"
        drain()
        assert v.sim.policy_name == "no_wrench_s2"
        pp.variant.value = "ours"  # ours has a seed 2: it is kept
        drain()
        assert v.sim.policy_name == "ours_s2" and pp.seed.value == "2"
        pp.variant.value = "teacher"  # one seed: its first
        drain()
        assert v.sim.policy_name == "teacher" and pp.seed.options == ("0",)
        loco = v.sim.loco
        pp.seed.value = "0"  # unchanged: nothing restarts
        pp.pick_item("0")
        drain()
        assert v.sim.loco is loco and v.sim.policy_name == "teacher"
        pp.variant.value = SNAPSHOTS_GROUP
        drain()
        first = next(iter(pp.menu[SNAPSHOTS_GROUP]))
        assert v.sim.policy_name == snapshot_name(first) and pp.seed.value == first
    finally:
        v.sim.close()
        v.server.stop()
