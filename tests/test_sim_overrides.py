"""--set overrides of the sim tools: parsed, and unknown settings refused with their names."""
import pytest

from sim.deployment import parse_overrides, unknown_overrides
from sim.plant.settings import PlantSettings
from sim.probe_grasp_holds import main as probe_grasp_holds


def test_unknown_sections_and_keys_are_named():
    overrides = parse_overrides(["plant.tong_ground_friction=0.7", "plant.grip=2", "crane.slew=1"])
    assert overrides["plant"]["tong_ground_friction"] == 0.7
    assert unknown_overrides(overrides, {"plant": PlantSettings}) == ["plant.grip", "crane.slew"]


@pytest.mark.parametrize("item, says", [("plant.grip=2", "not plant settings: ['plant.grip']"),
                                        ("tong_ground_friction", "expected section.key=value")])
def test_the_grasp_probe_refuses_a_bad_set_before_building_a_plant(item, says, capsys):
    with pytest.raises(SystemExit) as exit_:
        probe_grasp_holds(["--set", item])
    out = capsys.readouterr()
    assert says in out.err + str(exit_.value.code)
