"""The robot's display (paper 4.1.3, Display Motor Codelet's device).

A screen on top of the robot showing text to people nearby.  It shows the
last `DisplayText` it was sent; loggers and the replay read `shown_text`.

Ports: input display_text (abstract DisplayText), output shown_text (abstract).
"""

from __future__ import annotations


from troca_drake.interfaces import DisplayText, abstract_value
from troca_drake.leaf import NOTHING, LeafSystem, eval_or


class RobotDisplay(LeafSystem):
    def __init__(self, name: str, period: float = 0.5):
        super().__init__()
        self.set_name(f"{name}.display")
        self._input = self.DeclareAbstractInputPort("display_text", abstract_value(DisplayText()))
        self._shown = self.DeclareAbstractState(abstract_value(DisplayText()))
        self.DeclareStateOutputPort("shown_text", self._shown)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _update(self, context, state):
        text = eval_or(self._input, context, DisplayText())
        if not isinstance(text, DisplayText):
            text = DisplayText((f"<unreadable display text: {type(text).__name__}>",))
        if text == context.get_abstract_state(int(self._shown)).get_value():
            return NOTHING
        state.get_mutable_abstract_state(int(self._shown)).set_value(text)
