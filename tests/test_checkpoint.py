"""A generator checkpoint belongs to its parameters (issue 25, kind 9): one of other
parameters is refused, kept as it was, never overwritten or deleted; the default path
carries the parameters' digest, so reusing an output name cannot reach another run's."""

import json

import numpy as np
import pytest

from granfem.errors import InputError
from granfem.generator.checkpoint import load_checkpoint, save_checkpoint
from granfem.generator.gas import initial_gas
from granfem.generator.generate import default_checkpoint, main
from granfem.generator.params import params_digest, resolve_params
from granfem.generator.protocol import generate, make_dem

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass

A = resolve_params({"n": 30, "seed": 1})
B = resolve_params({"n": 30, "seed": 2})


def checkpoint_of(path, params):
    """A real checkpoint of ``params``: the DEM of its gas, as the search saves it."""
    dem = make_dem(params, *initial_gas(params))
    save_checkpoint(path, params, "relax", dem, {"elapsed": 1.5})
    return path


def test_a_checkpoint_of_other_parameters_is_refused_and_kept(tmp_path):
    path = checkpoint_of(tmp_path / "a.ckpt.npz", A)
    before = path.read_bytes()
    with pytest.raises(InputError) as info:
        generate(B, progress=False, checkpoint=path)
    assert info.value.field == "checkpoint" and params_digest(A) in info.value.expected
    assert "seed = 1" in info.value.expected
    assert path.read_bytes() == before  # neither overwritten nor deleted


def test_a_checkpoint_of_the_same_parameters_is_loaded(tmp_path):
    path = checkpoint_of(tmp_path / "a.ckpt.npz", A)
    meta, snaps = load_checkpoint(path, A)
    assert meta["params_digest"] == params_digest(A) and meta["stage"] == "relax"
    np.testing.assert_array_equal(snaps["dem"]["x"], make_dem(A, *initial_gas(A)).x)


def test_a_checkpoint_without_digest_is_judged_by_its_parameters(tmp_path):
    """Checkpoints written before the digest: the stored parameters decide."""
    path = checkpoint_of(tmp_path / "a.ckpt.npz", A)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta_json"]))
    del meta["params_digest"]
    arrays["meta_json"] = np.array(json.dumps(meta))
    np.savez(path, **arrays)
    assert load_checkpoint(path, A)[0]["params"] == A
    with pytest.raises(InputError):
        load_checkpoint(path, B)


def test_the_default_checkpoint_is_named_by_the_parameters(tmp_path):
    out = tmp_path / "packing.h5"
    assert default_checkpoint(out, A) != default_checkpoint(out, B)
    assert params_digest(A) in default_checkpoint(out, A).name
    assert default_checkpoint(out, A).parent == tmp_path


def test_the_command_line_refuses_another_runs_checkpoint_before_the_work(tmp_path, capsys):
    path = checkpoint_of(tmp_path / "c.npz", A)
    before = path.read_bytes()
    status = main(["--n", "30", "--seed", "2", "--checkpoint", str(path),
                   "-o", str(tmp_path / "p.h5")])
    err = capsys.readouterr().err
    assert status == 1 and "'checkpoint'" in err and "[generate" not in err
    assert path.read_bytes() == before and not (tmp_path / "p.h5").exists()


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04garbage", b"\x93NUMPY not a zip"])
def test_a_file_that_is_not_a_checkpoint_is_refused(tmp_path, content):
    path = tmp_path / "c.npz"
    path.write_bytes(content)
    with pytest.raises(InputError) as info:
        load_checkpoint(path, A)
    assert info.value.field == "checkpoint"
    assert path.read_bytes() == content


def test_a_npz_of_other_arrays_is_not_a_checkpoint(tmp_path):
    path = tmp_path / "c.npz"
    np.savez(path, meta_json=np.array(json.dumps({"params": A})), other_x=np.zeros(3))
    with pytest.raises(InputError) as info:
        load_checkpoint(path, A)
    assert "not the fields" in info.value.expected
