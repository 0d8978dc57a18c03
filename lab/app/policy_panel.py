"""The Control tab's Policy folder: a variant, then its seed or training run
(``lab.learning.manifest.policy_menu``), and the running policy's description."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

from lab.deploy.sim import AlmaSim
from lab.learning.manifest import available_policies, menu_position, policy_menu


class PolicyPanel:
    """Two dropdowns over the policy menu. Their callbacks run in the sim thread (``bind``
    queues them there); setting a dropdown from here calls them too, and a pick that
    lands on the running policy changes nothing."""

    def __init__(self, gui: viser.GuiApi, sim: Callable[[], AlmaSim],
                 bind: Callable[[Any, Callable[[str], None]], None]) -> None:  # fmt: skip
        self._sim = sim
        self.menu = policy_menu(sim().policy_names())
        group, item = menu_position(self.menu, sim().policy_name)
        self.variant = gui.add_dropdown("variant", list(self.menu), initial_value=group)
        self.seed = gui.add_dropdown("seed / run", list(self.menu[group]), initial_value=item)
        self.text = gui.add_markdown(self.blurb())
        bind(self.variant, self.pick_variant)
        bind(self.seed, self.pick_item)

    def pick_variant(self, group: str) -> None:
        """A variant picked: its seed (or run) list, keeping the running policy's seed
        where the variant has it (else its first), and that policy."""
        items = self.menu.get(group)
        if items is None:
            return
        running = menu_position(self.menu, self._sim().policy_name)[1]
        item = running if running in items else next(iter(items))
        self.seed.options = list(items)  # may set the value: its callback finds no change
        self.seed.value = item
        self.set_policy(items[item])

    def pick_item(self, item: str) -> None:
        name = self.menu.get(str(self.variant.value), {}).get(item)
        if name is not None:
            self.set_policy(name)

    def show(self) -> None:
        """Both dropdowns at the running policy (their callbacks then find no change)."""
        group, item = menu_position(self.menu, self._sim().policy_name)
        self.variant.value = group
        self.seed.options = list(self.menu[group])
        self.seed.value = item

    def set_policy(self, name: str) -> None:
        sim = self._sim()
        if name == sim.policy_name:
            return  # already running: a dropdown set to show it, not a new pick
        try:
            sim.set_policy(name)
        except ValueError as e:
            self.show()  # the previous one keeps running
            raise ValueError(f"policy not switched, {sim.policy_name!r} kept: {e}") from e
        self.text.content = self.blurb()

    def blurb(self) -> str:
        """The line under the dropdowns: the running policy's description and checkpoint."""
        sim = self._sim()
        if sim.policy is None:
            return "No policy: the legs hold the stance under the joint PD."
        entry = available_policies().get(sim.policy_name)
        what = entry.description if entry is not None else ""
        return f"{what} ({sim.policy.path.parent.name}/{sim.policy.path.name})"
