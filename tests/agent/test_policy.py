"""Policy artifact: round trip, manifest checks, numpy vs TorchScript, bad files."""

import numpy as np
import pytest
import torch

from agent import policy
from agent.errors import ConfigError
from agent.features import FEATURE_VERSION, n_features


def manifest(dim=2, **over):
    base = dict(
        feature_version=FEATURE_VERSION,
        dim=dim,
        exchanges=3,
        n_features=n_features(dim),
        exchange="sum",
        architecture="mlp",
        group_relay=False,
        a_max=1.0,
        training={"episodes": 1},
        data_hash="abc",
        metrics={"val": 1.0},
    )
    return policy.Manifest(**(base | over))


@pytest.fixture
def artifact(tmp_path):
    torch.manual_seed(0)
    model = policy.build(2)
    model.in_scale.copy_(torch.linspace(0.5, 3.0, 56, dtype=torch.float64))  # saved with it
    return model, policy.export(model, manifest(), tmp_path / "p.pt")


def test_round_trip_keeps_weights_manifest_and_outputs(artifact):
    model, path = artifact
    loaded = policy.load(path, dim=2)
    assert loaded.manifest == manifest()
    z = np.random.default_rng(0).normal(scale=3, size=(50, 56))
    with torch.no_grad():
        expected = model(torch.from_numpy(z)).numpy()
    np.testing.assert_allclose(loaded.act_torch(z), expected, atol=1e-12)
    np.testing.assert_allclose(loaded.act(z), expected, atol=1e-12)  # numpy path = artifact
    assert np.abs(loaded.act(z * 100)).max() <= 1.0  # clipped to a_max


@pytest.mark.parametrize(
    ("over", "field"),
    [
        ({"dim": 3, "n_features": 21}, "dim"),
        ({"exchanges": 2}, "inputs"),
        ({"feature_version": "old"}, "feature_version"),
    ],
)
def test_mismatched_manifest_is_refused_naming_the_field(tmp_path, over, field):
    path = policy.export(policy.build(2), manifest(**over), tmp_path / "p.pt")
    with pytest.raises(ConfigError, match=field):
        policy.load(path, dim=2)


def test_bad_policy_files_give_one_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        policy.load(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00garbage")
    with pytest.raises(ConfigError, match="not a TorchScript file"):
        policy.load(junk)
    bare = tmp_path / "bare.pt"
    torch.jit.save(torch.jit.script(policy.build(2)), str(bare))  # no manifest inside
    with pytest.raises(ConfigError, match="no valid manifest"):
        policy.load(bare)


def test_unknown_exchange_mode_is_refused(tmp_path):
    path = policy.export(policy.build(2), manifest(exchange="max"), tmp_path / "p.pt")
    with pytest.raises(ConfigError, match="exchange"):
        policy.load(path, dim=2)


def test_linear_path_round_trips_and_numpy_matches_torchscript(tmp_path):
    torch.manual_seed(1)
    model = policy.build(3, architecture="mlp+linear")
    with torch.no_grad():
        model.linear.weight.normal_()
    path = policy.export(model, manifest(dim=3, architecture="mlp+linear"), tmp_path / "p.pt")
    loaded = policy.load(path, dim=3)
    z = np.random.default_rng(1).normal(size=(20, 84)) * 0.05
    np.testing.assert_allclose(loaded.act(z), loaded.act_torch(z), atol=1e-12)
    assert np.abs(loaded.w_lin).sum() > 0


def test_plain_mlp_keeps_its_linear_path_frozen_at_zero():
    model = policy.build(2)
    assert not model.linear.weight.requires_grad
    assert torch.count_nonzero(model.linear.weight) == 0


def test_exchange_count_comes_from_the_manifest(tmp_path):
    path = policy.export(policy.build(2, exchanges=5), manifest(exchanges=5), tmp_path / "p.pt")
    assert policy.load(path, dim=2).manifest.exchanges == 5
    with pytest.raises(ConfigError, match="exchanges"):
        policy.load(path, dim=2, exchanges=3)


@pytest.fixture
def setting_artifact(tmp_path):
    torch.manual_seed(1)
    model = policy.build(2, architecture="mlp+linear", setting_inputs=True)
    with torch.no_grad():
        model.linear.weight.normal_()
        model.in_scale.copy_(torch.linspace(0.5, 3.0, 59, dtype=torch.float64))
    trained = {"radius_m": [4.0, 12.0], "d_same_m": [2.0, 5.0], "d_diff_m": [4.0, 10.0]}
    m = manifest(architecture="mlp+linear", setting_inputs=True, trained_range=trained)
    return model, policy.export(model, m, tmp_path / "p.pt")


def test_a_policy_with_setting_inputs_folds_the_setting_into_its_biases(setting_artifact):
    model, path = setting_artifact
    setting = policy.Setting(6.0, 3.0, 5.0)
    pol = policy.load(path, dim=2, setting=setting)
    z = np.random.default_rng(0).normal(scale=3, size=(40, 56))  # what a robot computes
    with torch.no_grad():  # the module, fed the setting after the robot's inputs
        full = np.concatenate([z, np.broadcast_to(setting.values(), (40, 3))], axis=1)
        expected = model(torch.from_numpy(full)).numpy()
    np.testing.assert_allclose(pol.act(z), expected, atol=1e-12)
    np.testing.assert_allclose(pol.act_torch(z), expected, atol=1e-12)
    np.testing.assert_allclose(pol.act_into(z.copy(), {}), expected, atol=1e-12)
    other = pol.at(policy.Setting(12.0, 5.0, 10.0))  # another run's setting: other commands
    assert np.abs(other.act(z) - pol.act(z)).max() > 1e-3
    assert pol.at(setting) is pol and np.shares_memory(other._w_in, pol._w_in)
    with pytest.warns(policy.SettingWarning):  # beyond the trained range: held to its edge
        beyond = pol.at(policy.Setting(30.0, 5.0, 10.0))
    np.testing.assert_allclose(beyond.act(z), other.act(z), atol=1e-12)
    np.testing.assert_allclose(beyond.act_torch(z), other.act(z), atol=1e-12)


def test_a_policy_with_setting_inputs_refuses_to_act_without_a_setting(setting_artifact):
    _, path = setting_artifact
    pol = policy.load(path, dim=2)
    with pytest.raises(ConfigError, match="setting"):
        pol.act(np.zeros((1, 56)))


def test_a_setting_outside_the_trained_range_warns_in_one_line_naming_it(setting_artifact):
    _, path = setting_artifact
    with pytest.warns(policy.SettingWarning) as caught:
        policy.load(path, dim=2, setting=policy.Setting(3.0, 3.0, 5.0))
    (w,) = caught
    text = str(w.message)
    assert "\n" not in text and "radius_m 3 (trained 4..12)" in text and "d_same" not in text
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # inside the range: no warning
        policy.load(path, dim=2, setting=policy.Setting(8.0, 3.0, 5.0))


def _odd_artifact(tmp_path, odd_manifest=True):
    torch.manual_seed(2)
    model = policy.build(
        2, architecture="mlp+linear", group_relay=True, setting_inputs=True, odd=True
    )
    with torch.no_grad():
        model.linear.weight.normal_()
        model.hidden.bias.normal_()  # biases a plain network would answer zero inputs with
        model.out.bias.normal_()
    n_in = model.in_scale.numel()
    trained = {"radius_m": [4.0, 12.0], "d_same_m": [2.0, 5.0], "d_diff_m": [4.0, 10.0]}
    m = manifest(
        architecture="mlp+linear",
        group_relay=True,
        setting_inputs=True,
        trained_range=trained,
        odd=odd_manifest,
    )
    return model, n_in, policy.export(model, m, tmp_path / "p.pt")


def test_an_odd_policy_answers_a_reflected_neighbourhood_with_the_reflected_command(tmp_path):
    model, n_in, path = _odd_artifact(tmp_path)
    setting = policy.Setting(6.0, 3.0, 5.0)
    pol = policy.load(path, dim=2, setting=setting)
    sign = policy.parity(2, 3, True, False)  # a robot's inputs, without the setting
    assert len(sign) == n_in - 3 and set(sign) == {-1.0, 1.0}
    z = np.random.default_rng(3).normal(size=(40, n_in - 3))
    with torch.no_grad():  # the numpy forms are the module's own answer
        full = np.concatenate([z, np.broadcast_to(setting.values(), (40, 3))], axis=1)
        expected = model(torch.from_numpy(full)).numpy()
    np.testing.assert_allclose(pol.act(z), expected, atol=1e-12)
    np.testing.assert_allclose(pol.act_torch(z), expected, atol=1e-12)
    np.testing.assert_allclose(pol.act_into(z.copy(), {}), expected, atol=1e-12)
    np.testing.assert_allclose(pol.act(z * sign), -pol.act(z), atol=1e-12)
    assert np.abs(pol.act(z)).max() > 1e-2  # not an answer that is zero everywhere
    # A robot at rest that hears nobody: every input zero. Its command is zero at any setting,
    # though the network's biases are not.
    for s in (setting, policy.Setting(12.0, 5.0, 10.0)):
        assert np.abs(pol.at(s).act(np.zeros(n_in - 3))).max() < 1e-15


def test_an_odd_policy_is_a_plain_readout_of_twice_the_hidden_units_for_the_agent(tmp_path):
    _, n_in, path = _odd_artifact(tmp_path)
    pol = policy.load(path, dim=2)
    assert pol.w1.shape == (2 * policy.HIDDEN, n_in - 3) and not pol.b2.any()


def test_a_manifest_that_misstates_the_readout_s_symmetry_is_refused(tmp_path):
    _, _, path = _odd_artifact(tmp_path, odd_manifest=False)
    with pytest.raises(ConfigError, match="odd"):
        policy.load(path, dim=2)
