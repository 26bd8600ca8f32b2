"""Growth and compaction of the Gaussian store keep values, gradients, moments and statistics aligned."""

import numpy as np
import pytest

from fields.gaussians import GaussianStore


def fill_state(store, rng):
    """Give every field of the live rows a distinct random value."""
    state = store.snapshot()
    for key, value in state.items():
        state[key] = rng.normal(size=value.shape).astype(value.dtype) if value.dtype.kind == "f" else \
            rng.integers(0, 100, size=value.shape).astype(value.dtype)
    store.restore(state, store.count)
    return state


def random_params(rng, n, n_sh):
    return dict(mean=rng.normal(size=(n, 3)), quat=rng.normal(size=(n, 4)), log_scale=rng.normal(size=(n, 3)),
                opacity=rng.normal(size=n), sh=rng.normal(size=(n, n_sh, 3)))


def test_append_past_capacity_doubles_and_keeps_everything():
    rng = np.random.default_rng(0)
    store = GaussianStore(4, sh_degree=1)
    store.set_params(**random_params(rng, 3, 4))
    before = fill_state(store, rng)
    extra = {("param", k): v for k, v in random_params(rng, 6, 4).items()}
    store.append(extra)
    assert store.count == 9 and store.capacity == 16
    after = store.snapshot()
    for key, value in before.items():
        np.testing.assert_array_equal(after[key][:3], value, err_msg=str(key))
        if key[0] == "param":
            np.testing.assert_array_equal(after[key][3:], extra[key], err_msg=str(key))
        else:  # new Gaussians start with zero gradients, moments and statistics
            np.testing.assert_array_equal(after[key][3:], 0, err_msg=str(key))
    # the live gradient fields are the new tree's (no dangling references to the destroyed one)
    assert store.mean.grad.shape == (16,)


def test_compaction_keeps_order_and_alignment():
    rng = np.random.default_rng(1)
    store = GaussianStore(8, sh_degree=0)
    store.set_params(**random_params(rng, 7, 1))
    state = fill_state(store, rng)
    keep = np.array([True, False, True, True, False, False, True])
    store.compact(keep)
    assert store.count == 4
    after = store.snapshot()
    for key, value in state.items():
        np.testing.assert_array_equal(after[key], value[keep], err_msg=str(key))
    # rows past the live count are cleared in every field, so a later append cannot resurrect
    # stale values
    for key, f in store._all_fields():
        assert np.all(f.to_numpy()[4:] == 0), key


def test_row_transfers_copy_the_first_rows_of_every_field_kind():
    import taichi as ti
    from fields.transfer import rows_from_numpy, rows_to_numpy
    rng = np.random.default_rng(2)
    fields = {"scalar": ti.field(float, shape=9), "int": ti.field(ti.i32, shape=9),
              "vector": ti.Vector.field(3, float, shape=9), "matrix": ti.Matrix.field(4, 3, float, shape=9)}
    for name, f in fields.items():
        full = rng.normal(size=f.to_numpy().shape) * 100
        f.from_numpy(full.astype(f.to_numpy().dtype))
        whole = f.to_numpy()
        np.testing.assert_array_equal(rows_to_numpy(f, 5), whole[:5], err_msg=name)
        assert rows_to_numpy(f, 0).shape == (0,) + whole.shape[1:]
        new = (rng.normal(size=(3,) + whole.shape[1:]) * 100).astype(whole.dtype)
        rows_from_numpy(f, new, clear_until=6)  # rows 3..5 were live, 6.. are left alone
        after = f.to_numpy()
        np.testing.assert_array_equal(after[:3], new, err_msg=name)
        np.testing.assert_array_equal(after[3:6], 0, err_msg=name)
        np.testing.assert_array_equal(after[6:], whole[6:], err_msg=name)
    with pytest.raises(ValueError, match="do not fit"):
        rows_from_numpy(fields["vector"], np.zeros((3, 4)))
    with pytest.raises(ValueError, match="do not fit"):
        rows_from_numpy(fields["scalar"], np.zeros(10))


def test_rendering_follows_the_store_after_growth(renderer):
    from dpgs_ti.camera import Camera
    from dpgs_ti.testing.reference_render import render_ref

    rng = np.random.default_rng(2)
    store = GaussianStore(2, sh_degree=0)
    params = random_params(rng, 2, 1)
    params["mean"] *= 0.3
    params["log_scale"] = rng.uniform(-2.0, -1.2, size=(2, 3))
    store.set_params(**params)
    more = random_params(rng, 5, 1)
    more["mean"] *= 0.3
    more["log_scale"] = rng.uniform(-2.0, -1.2, size=(5, 3))
    store.append({("param", k): v for k, v in more.items()})
    cam = Camera.look_at([0, 0, -3], [0, 0, 0], [0, -1, 0], 50.0, 50.0, 20.0, 15.0, 40, 30)
    renderer.render(store, cam, 0)
    expected = render_ref(store.get_params(), cam, renderer.cfg)
    np.testing.assert_allclose(renderer.frames.to_numpy(0)["color"], expected["color"], atol=1e-9)


@pytest.mark.parametrize("bad", ["shape", "nan"])
def test_bad_parameters_are_rejected(bad):
    rng = np.random.default_rng(3)
    store = GaussianStore(4, sh_degree=0)
    params = random_params(rng, 3, 1)
    if bad == "shape":
        params["quat"] = params["quat"][:, :3]
    else:
        params["mean"][1, 2] = np.nan
    with pytest.raises(ValueError, match="quat" if bad == "shape" else "mean"):
        store.set_params(**params)
