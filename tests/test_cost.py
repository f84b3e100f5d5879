"""The cost J of equation (1): values, horizon scaling, taxel masks and input checks."""

import pytest
import torch

from hmpc.keys import N_TAXELS, TAXELS_FIST, TAXELS_FOREARM, TAXELS_UPPER_ARM
from hmpc.mpc.cost import HapticCost, taxel_weights


def test_taxel_groups_partition_the_force_map():
    covered = torch.zeros(N_TAXELS, dtype=torch.int64)
    for group in (TAXELS_FIST, TAXELS_FOREARM, TAXELS_UPPER_ARM):
        covered[group] += 1
    assert covered.tolist() == [1] * N_TAXELS
    assert TAXELS_FIST == slice(0, 9) and TAXELS_UPPER_ARM == slice(25, 37)


def test_default_weights_match_equation_1():
    cost = HapticCost()
    force_map = torch.zeros(N_TAXELS)
    force_map[[0, 12, 30]] = torch.tensor([1.0, 2.0, 3.0])  # L1 norm 6 N
    action = torch.tensor([0.1, 0.05, -0.02, -0.01])
    h = 20
    expected = 0.5 * 6.0**2 - 20.0 * h * 0.1 + 0.5 * h * 0.01
    assert cost(force_map, action, h).item() == pytest.approx(expected, rel=1e-6)


def test_progress_and_yaw_scale_with_horizon_force_does_not():
    cost = HapticCost(w_force=1.0, w_progress=2.0, w_yaw=3.0)
    force_map = torch.full((N_TAXELS,), 0.1)
    action = torch.tensor([0.1, 0.0, 0.0, 0.02])
    per_step = -2.0 * 0.1 + 3.0 * 0.02
    force_term = (0.1 * N_TAXELS) ** 2
    for h in (1, 5, 20, 100):
        assert cost(force_map, action, h).item() == pytest.approx(
            force_term + h * per_step, abs=1e-4
        )


def test_only_the_direction_component_of_velocity_is_rewarded():
    lateral = torch.tensor([0.0, 0.1, 0.1, 0.0])
    zero_force = torch.zeros(N_TAXELS)
    assert HapticCost()(zero_force, lateral, 20).item() == 0.0
    along_y = HapticCost(direction=(0.0, 1.0, 0.0))(zero_force, lateral, 20).item()
    assert along_y == pytest.approx(-20.0 * 20 * 0.1)


def test_gripper_frame_direction_turns_with_the_measured_yaw():
    cost = HapticCost(direction_frame="gripper")
    zero_force = torch.zeros(3, N_TAXELS)
    forward = torch.tensor([0.1, 0.0, 0.0, 0.0])
    along_upper_arm = torch.tensor([0.0, 0.1, 0.0, 0.0])
    yaw = torch.tensor([0.0, torch.pi / 4, torch.pi / 2])
    # Heading 0 is the paper's torso-frame cost; a quarter turn rewards +Y instead of +X.
    torch.testing.assert_close(cost(zero_force[:1], forward, 20, yaw[:1]), torch.tensor([-40.0]))
    torch.testing.assert_close(
        cost(zero_force, along_upper_arm, 20, yaw),
        torch.tensor([0.0, -40.0 * 2**-0.5, -40.0]),
        atol=1e-4,
        rtol=0,
    )
    # Per-env yaw broadcasts over a (B, K) candidate axis.
    actions = torch.stack([forward, along_upper_arm])  # (K=2, 4)
    costs = cost(torch.zeros(2, 2, N_TAXELS), actions, 20, torch.tensor([[0.0], [torch.pi / 2]]))
    assert costs.argmin(-1).tolist() == [0, 1]
    # Any d_bar, any velocity: v . R_z(psi) d_bar, with R_z written out.
    d_bar, psi = torch.tensor([0.6, -0.3, 0.5]), torch.tensor([0.3, -1.2, 2.5])
    v = torch.tensor([[0.05, 0.02, -0.04], [0.0, -0.1, 0.03], [0.08, 0.06, 0.0]])
    turned = torch.stack(
        [
            d_bar[0] * psi.cos() - d_bar[1] * psi.sin(),
            d_bar[0] * psi.sin() + d_bar[1] * psi.cos(),
            d_bar[2].expand(3),
        ],
        -1,
    )
    general = HapticCost(direction=d_bar.tolist(), direction_frame="gripper", w_yaw=0.0)
    torch.testing.assert_close(
        general(zero_force, torch.cat([v, torch.zeros(3, 1)], -1), 20, psi),
        -20.0 * 20 * (v * turned).sum(-1),
    )
    with pytest.raises(ValueError, match="needs the gripper yaw"):
        cost(zero_force, forward, 20)
    with pytest.raises(ValueError, match="yaw contains NaN"):
        cost(zero_force, forward, 20, torch.full((3,), float("nan")))
    with pytest.raises(ValueError, match="unknown direction_frame 'world'"):
        HapticCost(direction_frame="world")


def test_taxel_mask_selects_body_parts():
    force_map = torch.zeros(2, N_TAXELS)
    force_map[0, TAXELS_FIST] = 1.0  # 9 N on the fist
    force_map[1, TAXELS_UPPER_ARM] = 1.0  # 12 N on the upper arm
    still = torch.zeros(4)
    fist_only = HapticCost(taxels=["fist"])(force_map, still, 20)
    assert fist_only.tolist() == pytest.approx([0.5 * 81.0, 0.0])
    weighted = HapticCost(taxels={"fist": 2.0, "upper_arm": 0.5})(force_map, still, 20)
    assert weighted.tolist() == pytest.approx([0.5 * 18.0**2, 0.5 * 6.0**2])
    explicit = torch.zeros(N_TAXELS)
    explicit[TAXELS_UPPER_ARM] = 1.0
    assert HapticCost(taxels=explicit)(force_map, still, 20).tolist() == pytest.approx([0, 72])


def test_negative_predicted_forces_count_by_magnitude():
    force_map = torch.zeros(N_TAXELS)
    force_map[3] = -2.0
    assert HapticCost()(force_map, torch.zeros(4), 1).item() == pytest.approx(0.5 * 4.0)


def test_broadcasts_envs_by_candidates():
    cost = HapticCost()
    force_map = torch.rand(3, 28, N_TAXELS)
    actions = torch.rand(28, 4)
    out = cost(force_map, actions, 20)
    assert out.shape == (3, 28)
    assert out[2, 5].item() == pytest.approx(cost(force_map[2, 5], actions[5], 20).item())


@pytest.mark.parametrize(
    ("force_map", "action", "horizon", "error", "match"),
    [
        (torch.zeros(36), torch.zeros(4), 20, ValueError, "37 taxels"),
        (torch.zeros(37), torch.zeros(3), 20, ValueError, "4 entries"),
        (torch.full((37,), float("nan")), torch.zeros(4), 20, ValueError, "force_map.*NaN"),
        (torch.zeros(37), torch.tensor([0.1, 0, 0, float("inf")]), 20, ValueError, "action"),
        (torch.zeros(37), torch.zeros(4), 0, ValueError, ">= 1"),
        (torch.zeros(37), torch.zeros(4), 2.0, TypeError, "int"),
    ],
)
def test_bad_inputs_raise_clear_errors(force_map, action, horizon, error, match):
    with pytest.raises(error, match=match):
        HapticCost()(force_map, action, horizon)


def test_bad_settings_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown body part 'hand'"):
        taxel_weights(["hand"])
    with pytest.raises(ValueError, match="shape"):
        HapticCost(taxels=torch.ones(10))
    with pytest.raises(ValueError, match=">= 0"):
        HapticCost(taxels=-torch.ones(N_TAXELS))
    with pytest.raises(ValueError, match="w_yaw"):
        HapticCost(w_yaw=-1.0)
    with pytest.raises(ValueError, match="direction"):
        HapticCost(direction=(1.0, 0.0))
    with pytest.raises(ValueError, match="unknown cost settings"):
        HapticCost.from_config({"w_force": 1.0, "w_foce": 2.0})


def test_from_config_reads_the_recipe_section():
    cost = HapticCost.from_config(
        {"w_force": 1.0, "w_progress": 0.0, "w_yaw": 0.0, "taxels": ["forearm"]}
    )
    assert cost.taxel_weights[TAXELS_FOREARM].tolist() == [1.0] * 16
    assert cost.taxel_weights.sum().item() == 16.0
