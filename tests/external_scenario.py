"""The ICE3 example with its front coach an external vehicle (``kind = "external"``): the
scenario of tests/unit/test_external_vehicles.py and tests/integration/test_foreign_participant.py."""

from __future__ import annotations

from conftest import SCENARIOS

TRAIN = SCENARIOS / "ice3-train-two-span-psd.toml"
NAMES = (
    'dof_names = ["body.z", "body.pitch", "bogie1.z", "bogie1.pitch", "bogie2.z", "bogie2.pitch",\n'
    '             "wheelset1.z", "wheelset2.z", "wheelset3.z", "wheelset4.z"]'
)
COACHES = """[[vehicles]]
kind = "car2d"
preset = "ice3"
position = -10.0        # front wheelset 10 m before the bridge
repeat = 4              # four coaches ...
spacing = 25.0          # ... one every 25 m [m]"""
# the ICE3 coach as an external vehicle: its layout as the built-in car2d has it (its static
# wheel load: (47800 + 2 * 3500 + 4 * 1800) kg * 9.81 m/s^2 / 4 = 152055 N)
EXTERNAL = """[[vehicles]]
kind = "external"
position = -10.0
n_dof = 10
contact_offsets = [0.0, 2.5, 17.375, 19.875]
static_loads = [152055.0, 152055.0, 152055.0, 152055.0]
dof_names = ["body.z", "body.pitch", "bogie1.z", "bogie1.pitch", "bogie2.z", "bogie2.pitch",
             "wheelset1.z", "wheelset2.z", "wheelset3.z", "wheelset4.z"]
{extra}
[[vehicles]]
kind = "car2d"
preset = "ice3"
position = -35.0
repeat = 3
spacing = 25.0"""


def mixed_text(extra: str = "", duration: float = 0.1) -> str:
    """The ICE3 example with its front coach external (``extra``: more keys of that entry)."""
    text = TRAIN.read_text()
    assert COACHES in text
    text = text.replace(COACHES, EXTERNAL.format(extra=extra))
    return text.replace("# duration: default", f"duration = {duration}  # default")
