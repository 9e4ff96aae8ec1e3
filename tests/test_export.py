"""Exported policy (SPEC section 6): JAX/NumPy parity, NumPy-only import, bad files."""

import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.agents.sac import losses as sac
from quadjax.inference import Policy, PolicyFileError
from quadjax.policy.export import export_policy
from quadjax.policy.networks import deterministic_action
from quadjax.task.env import observation_normalization

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def actor_and_params():
    actor = sac.Actor(hidden=(32, 32))
    params = actor.init(jax.random.PRNGKey(3), jnp.zeros((1, 22)))
    # Larger weights than at init, so the parity test sees non-trivial actions.
    params = jax.tree.map(lambda x: x + 0.3 * jax.random.normal(jax.random.PRNGKey(4), x.shape), params)
    return actor, params


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory, actor_and_params):
    _, params = actor_and_params
    mean, std = observation_normalization()
    path = tmp_path_factory.mktemp("policy") / "policy.npz"
    export_policy(path, params, mean, std, action_scale=0.15, w_max=900.0, u_hover=0.5811, preset="paper",
                  metadata={"train_preset": "test"})
    return path


def test_numpy_actions_match_jax(policy_file, actor_and_params):
    actor, params = actor_and_params
    mean, std = observation_normalization()
    obs = np.random.default_rng(0).normal(size=(256, 22)).astype(np.float32) * 2
    jax_action = np.asarray(deterministic_action(actor, params, jnp.asarray(obs), mean, std))
    pi = Policy.load(policy_file)
    np_action = pi(obs)
    assert np_action.dtype == np.float32 and np_action.shape == (256, 4)
    assert np.max(np.abs(np_action - jax_action)) <= 1e-5
    assert np.std(np_action) > 0.05  # not a trivially constant policy
    # The same observation gives the same action alone or in a batch, bit for bit.
    single = pi(obs[0])
    assert single.shape == (4,)
    np.testing.assert_array_equal(np.stack([pi(o) for o in obs]), np_action)
    np.testing.assert_array_equal(pi(obs[:3]), np_action[:3])


def test_metadata_is_stored(policy_file):
    pi = Policy.load(policy_file)
    assert pi.preset == "paper" and pi.action_scale == pytest.approx(0.15) and pi.w_max == 900.0
    assert pi.metadata["meta_train_preset"] == "test"
    with np.load(policy_file, allow_pickle=False) as data:
        assert int(data["format_version"]) == 1 and int(data["obs_layout_version"]) == 1


def test_inference_imports_without_jax(policy_file):
    """quadjax.inference must run where importing jax fails."""
    code = textwrap.dedent(f"""
        import sys, importlib.abc
        class NoJax(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "jax" or name.startswith(("jax.", "jaxlib", "flax", "brax")):
                    raise ImportError("jax is blocked in this test")
        sys.meta_path.insert(0, NoJax())
        sys.path.insert(0, {str(ROOT)!r})
        from quadjax.inference import Policy
        import numpy as np
        pi = Policy.load({str(policy_file)!r})
        print(pi(np.zeros(22, np.float32)).tolist())
        assert "jax" not in sys.modules
        try:
            import jax  # noqa: F401  (proves the block works)
        except ImportError:
            print("blocked", file=sys.stderr)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "blocked" in out.stderr
    assert len(eval(out.stdout.strip())) == 4


def _rewrite(src: Path, dst: Path, **changes):
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    np.savez(dst, **arrays)
    return dst


@pytest.mark.parametrize("changes, message", [
    ({"format_version": np.asarray(99)}, "format_version 99"),
    ({"obs_layout_version": np.asarray(2)}, "obs_layout_version"),
    ({"layer0_weight": None}, "missing entry 'layer0_weight'"),
    ({"layer0_weight": np.zeros((21, 32), np.float32)}, "layer 0"),
    ({"obs_mean": np.zeros(21, np.float32)}, "obs_mean"),
    ({"obs_std": np.zeros(22, np.float32)}, "obs_std must be positive"),
    ({"preset": np.asarray(3)}, "preset"),
    ({"layer1_bias": np.full(32, np.nan, np.float32)}, "non-finite"),
    ({"layer0_bias": np.asarray(["a"] * 32)}, "'layer0_bias' must hold numbers"),
    ({"action_scale": np.asarray("0.15")}, "'action_scale' must hold numbers"),
    ({"action_scale": np.asarray(-0.15)}, "'action_scale' must be positive"),
    ({"w_max": np.asarray(np.nan)}, "'w_max' must be positive"),
    ({"u_hover": np.asarray(2.0)}, "'u_hover' must be positive and below 1"),
    ({"obs_mean": np.full(22, np.nan, np.float32)}, "obs_mean holds non-finite"),
    ({"layer9_weight": np.zeros((4, 4), np.float32)}, "also holds"),
    ({"format_version": np.asarray(np.nan)}, "'format_version' must be an integer, got nan"),
    ({"num_layers": np.asarray(2.7)}, "'num_layers' must be an integer, got 2.7"),
])
def test_mismatched_files_raise_clear_errors(policy_file, tmp_path, changes, message):
    bad = _rewrite(policy_file, tmp_path / "bad.npz", **changes)
    with pytest.raises(PolicyFileError, match=message):
        Policy.load(bad)


def test_truncated_and_missing_files(policy_file, tmp_path):
    data = policy_file.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(PolicyFileError, match="corrupt or truncated"):
        Policy.load(truncated)
    with pytest.raises(PolicyFileError, match="not found"):
        Policy.load(tmp_path / "nope.npz")
    with pytest.raises(PolicyFileError, match=r"is a directory; Policy.load reads one .npz file .*load_policy"):
        Policy.load(tmp_path)
    npy = tmp_path / "array.npz"  # a .npy under a .npz name: np.load alone would return an array
    with npy.open("wb") as f:
        np.save(f, np.zeros(3))
    with pytest.raises(PolicyFileError, match="not a zip archive"):
        Policy.load(npy)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(PolicyFileError, match="not a zip archive"):
        Policy.load(garbage)


class _LeavesAMark:
    """Unpickling this object creates the file at `path`: proof that a loader unpickled."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (Path.touch, (Path(self.path),))


def test_loading_never_unpickles(tmp_path, policy_file):
    """A valid policy plus one pickled entry: loading must refuse it, and never run the pickle."""
    mark = tmp_path / "unpickled"
    with np.load(policy_file, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    evil = tmp_path / "pickled.npz"
    np.savez(evil, **{**arrays, "meta_note": np.array([_LeavesAMark(mark)], dtype=object)})
    with zipfile.ZipFile(evil) as z:
        assert "meta_note.npy" in z.namelist()
    with pytest.raises(PolicyFileError, match=r"holds an object \(pickled\) array: .* never unpickled"):
        Policy.load(evil)
    assert not mark.exists()


def test_export_names_bad_arguments_and_writes_nothing(tmp_path, actor_and_params):
    _, params = actor_and_params
    args = dict(action_scale=0.15, w_max=900.0, u_hover=0.58, preset="paper")
    with pytest.raises(ValueError, match=r"actor_params must be the actor's Flax parameters, .* got list"):
        export_policy(tmp_path / "p.npz", [np.zeros((22, 4))], np.zeros(22), np.ones(22), **args)
    with pytest.raises(PolicyFileError, match=r"p.npz \(not written\): obs_std has shape \(21,\)"):
        export_policy(tmp_path / "p.npz", params, np.zeros(22), np.ones(21), **args)
    assert not (tmp_path / "p.npz").exists()


def test_export_refuses_metadata_a_reader_would_have_to_unpickle(tmp_path, actor_and_params):
    _, params = actor_and_params
    with pytest.raises(ValueError, match="metadata 'init_from' must be a number, a string"):
        export_policy(tmp_path / "p.npz", params, np.zeros(22), np.ones(22), action_scale=0.15, w_max=900.0,
                      u_hover=0.58, preset="paper", metadata={"init_from": None})
    assert not (tmp_path / "p.npz").exists()


def test_bad_observation_shape(policy_file):
    with pytest.raises(ValueError, match="22"):
        Policy.load(policy_file)(np.zeros(21))


@pytest.mark.parametrize("obs", [None, np.array([None] * 22), np.zeros(22, complex), np.array(["0.1"] * 22)])
def test_an_observation_of_no_real_numbers_is_refused(policy_file, obs):
    with pytest.raises(TypeError, match="observation must hold real numbers, got dtype"):
        Policy.load(policy_file)(obs)


def test_a_policy_prints_as_one_line(policy_file):
    """A notebook shows the policy, not its weights."""
    pi = Policy.load(policy_file)
    text = repr(pi)
    assert "\n" not in text and text.startswith(f"Policy(preset={pi.preset!r}, layers=22-")
    assert text.count("-") == len(pi.weights) and "-4," in text and "meta_" in text


def test_the_readmes_policy_example_runs_as_written(capsys, monkeypatch):
    """The README's block on flying an exported policy, as a flight engineer copies it (from the
    repository's root, where its path points): the shipped policy gives one float32 action in
    [-1, 1]^4 with the failed rotor's PWM observed at 0, and prints the file's metadata."""
    block = (ROOT / "README.md").read_text().split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(ROOT)
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)
    pi, obs, action = namespace["pi"], namespace["obs"], namespace["action"]
    assert isinstance(pi, Policy) and obs[18] == 0.0
    assert action.shape == (4,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1.0)
    np.testing.assert_array_equal(action, pi(obs[None])[0])
    assert capsys.readouterr().out.split() == [pi.preset, *(str(v) for v in (pi.action_scale, pi.w_max, pi.u_hover))]
