"""Effects: what a pure room of the daemon asks its shell to do, in the order it asks.

A room's handler changes only pure state (its own, the sequencer's, the home selector's) and
returns a list of effects; ``service.Daemon._perform`` carries them out one by one:

- ``say(severity, text, gcs)``: a console line and a log event, and a STATUSTEXT when ``gcs``;
- ``HOME_KNOWN``: the home was decided (r1 from it, the log's metadata written again);
- ``CHECK_SAFETY``: run the safety monitor now, at this sample's time;
- ``TICK``: let the sequencer act now (its commands go out);
- ``mission(out)``: what the autopilot mission asks (messages to send, notes, a plan to fly).

No state here: an effect is a tuple, so a test compares them with ``==``.
"""
from __future__ import annotations

HOME_KNOWN = ("home_known",)
CHECK_SAFETY = ("check_safety",)
TICK = ("tick",)


def say(severity: int, text: str, gcs: bool = False) -> tuple:
    return ("say", severity, text, gcs)


def mission(out) -> tuple:
    """What the autopilot mission asks (``mission_protocol.MissionOut``): sends, notes, a plan."""
    return ("mission", out)
