"""Every array argument is read by its values, not by its memory layout.

NumPy arrays from `scipy.io.loadmat`, `pandas.DataFrame.to_numpy()` or any `.T` view are
column-major (Fortran-ordered); slices are strided and `a[::-1]` has negative strides. For
each entry point that takes an array, every layout of the same values must give the result
of the C-ordered float64 copy, bit for bit (results compared as bytes, files as text):

- C order, Fortran order, axes permuted in memory, every-other-element strided views,
  reversed (negative-stride) views, big-endian float64, nested lists, and a `.mat` round
  trip through `scipy.io`;
- masked arrays (`numpy.ma`) are refused with a TypeError, except as demonstrations, where a
  masked entry is a missing one (the same result as NaN for that entry).

The random cases are seeded; the last test is a mutation fuzz of the converters themselves:
random shapes, dtypes and layouts, where each call either gives the C copy's bytes or the
C copy's exact error.
"""

import io

import numpy as np
import pytest
import scipy.io

import apcd

# --- layouts of the same values --------------------------------------------------------


def c_order(a):
    return np.ascontiguousarray(a, dtype=np.float64)


def fortran(a):
    return np.asfortranarray(a)


def permuted(a):
    """The axes stored in reverse order in memory (for 2-D: the `.T` of a C array)."""
    return np.ascontiguousarray(np.transpose(a)).transpose()


def strided(a):
    """A view taking every other element of a buffer twice the size along every axis."""
    big = np.full(tuple(2 * s for s in a.shape), 1e300)
    index = tuple(slice(None, None, 2) for _ in a.shape)
    big[index] = a
    return big[index]


def reversed_view(a):
    """Negative strides on every axis."""
    index = tuple(slice(None, None, -1) for _ in a.shape)
    return np.ascontiguousarray(a[index])[index]


def big_endian(a):
    return np.asarray(a).astype(">f8")


def nested_list(a):
    return np.asarray(a).tolist()


def via_mat(a):
    """Written and read back by scipy.io (MATLAB's column-major storage; loadmat returns a
    Fortran-ordered array). Only for 2-D arrays (MATLAB has no 1-D arrays)."""
    buf = io.BytesIO()
    scipy.io.savemat(buf, {"a": a})
    buf.seek(0)
    return scipy.io.loadmat(buf)["a"]


LAYOUTS = [fortran, permuted, strided, reversed_view, big_endian, nested_list]


def layouts_of(a):
    """(name, transformed) for every layout applicable to `a`, each checked to hold the
    values of `a` (and, for the NumPy ones, to be laid out as named)."""
    a = np.asarray(a, dtype=np.float64)
    out = []
    for layout in LAYOUTS + ([via_mat] if a.ndim == 2 else []):
        b = layout(a)
        assert np.array_equal(np.asarray(b, dtype=np.float64), a, equal_nan=True)
        out.append((layout.__name__, b))
    if a.ndim >= 2 and a.size > 1 and min(a.shape) > 1:
        names = dict(out)
        assert not names["fortran"].flags.c_contiguous
        assert not names["strided"].flags.contiguous
        assert all(s < 0 for s in names["reversed_view"].strides)
    return out


def same_bytes(x, y):
    """Bit-for-bit equality of two results (arrays, floats, strings, lists of them)."""
    if isinstance(x, str):
        return x == y
    if isinstance(x, (list, tuple)):
        return len(x) == len(y) and all(same_bytes(a, b) for a, b in zip(x, y))
    x, y = np.asarray(x), np.asarray(y)
    return x.shape == y.shape and x.dtype == y.dtype and x.tobytes() == y.tobytes()


def assert_layout_free(fn, *arrays):
    """fn(*arrays) equals fn(*layout(arrays)) for every layout, all arguments at once, and
    with one argument at a time in another layout."""
    reference = fn(*[c_order(a) for a in arrays])
    for i, a in enumerate(arrays):
        for name, b in layouts_of(a):
            args = [c_order(x) for x in arrays]
            args[i] = b
            got = fn(*args)
            assert same_bytes(got, reference), f"argument {i} in layout {name}"
    for layout in LAYOUTS:
        args = [layout(np.asarray(a, dtype=np.float64)) for a in arrays]
        assert same_bytes(fn(*args), reference), f"all arguments in layout {layout.__name__}"
    return reference


# --- seeded random linear-Gaussian cases -----------------------------------------------


def random_psd(rng, n, floor):
    a = rng.standard_normal((n, n))
    return a @ a.T / n + floor * np.eye(n)


def random_case(seed):
    """A random linear-Gaussian model's parameters (not all square, so that a transposed
    reading is caught by shape as well as by value) and demonstrations with gaps."""
    rng = np.random.default_rng(seed)
    n, m, p, T = rng.integers(2, 4), rng.integers(1, 3), rng.integers(2, 4), rng.integers(3, 7)
    params = {
        "initial_mean": rng.standard_normal(n),
        "initial_cov": random_psd(rng, n, 0.1),
        "F": 0.5 * rng.standard_normal((n, n + m)),
        "Q": random_psd(rng, n, 0.05),
        "S": random_psd(rng, m, 1.0),
        "G": rng.standard_normal((p, n + m)),
        "R": random_psd(rng, p, 0.2),
        "K": 0.1 * rng.standard_normal((m, n)),
        "g": rng.standard_normal(p),
    }
    demos = rng.standard_normal((3, T + 1, p))
    demos[rng.random(demos.shape) < 0.2] = np.nan
    states = rng.standard_normal((4, n))
    actions = rng.standard_normal((4, m))
    return int(T), params, demos, states, actions


def model_of(T, params):
    return apcd.LinearGaussianModel(horizon=T, **params)


SEEDS = range(6)


@pytest.mark.parametrize("seed", SEEDS)
def test_linear_model_parameters_any_layout(seed):
    T, params, _, _, _ = random_case(seed)
    names = list(params)

    def build(*arrays):
        return model_of(T, dict(zip(names, arrays))).to_json()

    assert_layout_free(build, *params.values())


@pytest.mark.parametrize("seed", SEEDS)
def test_per_step_parameters_any_layout(seed):
    T, params, _, _, _ = random_case(seed)
    rng = np.random.default_rng(1000 + seed)
    F = params["F"] + 0.01 * rng.standard_normal((T, *params["F"].shape))
    G = params["G"] + 0.01 * rng.standard_normal((T + 1, *params["G"].shape))
    g = params["g"] + rng.standard_normal((T + 1, len(params["g"])))

    def build(F, G, g):
        rest = {k: v for k, v in params.items() if k not in ("F", "G", "g")}
        per = {"F": apcd.per_step(F), "G": apcd.per_step(G), "g": apcd.per_step(g)}
        return model_of(T, {**rest, **per}).to_json()

    assert_layout_free(build, F, G, g)


@pytest.mark.parametrize("seed", SEEDS)
def test_demonstrations_any_layout(seed):
    T, params, demos, _, _ = random_case(seed)
    m = model_of(T, params)
    assert_layout_free(lambda d: apcd.log_evidence(m, d), demos)
    assert_layout_free(lambda d: apcd.natural(m, d).to_json(), demos)
    assert_layout_free(lambda d: apcd.vanilla(m, d).to_json(), demos)


def test_point_mass_evidence_from_fortran_demonstrations(point_mass):
    """The case of the report: the point-mass example's demonstrations in Fortran order."""
    m, d = point_mass["model"], point_mass["demos"]
    expected = apcd.log_evidence(m, np.ascontiguousarray(d))
    got = apcd.log_evidence(m, np.asfortranarray(d))
    assert got.tobytes() == expected.tobytes()
    assert np.all(expected > 250)  # about [280.5, 273.4, 259.0]


@pytest.mark.parametrize("seed", SEEDS)
def test_policy_queries_any_layout(seed):
    T, params, demos, X, U = random_case(seed)
    m = model_of(T, params)
    nat, van = apcd.natural(m, demos), apcd.vanilla(m, demos)
    for policy in (nat, van, van.components[0]):
        for t in (0, T):
            assert_layout_free(lambda x: policy.mean_action(t, x), X)
            assert_layout_free(lambda x, u: policy.log_prob(t, x, u), X, U)
            assert_layout_free(lambda x: policy.sample(t, x, seed=7), X)
    assert_layout_free(lambda x: van.weights(1, x), X)


@pytest.mark.parametrize("seed", SEEDS)
def test_tracking_teachers_any_layout(seed):
    rng = np.random.default_rng(2000 + seed)
    n, m, T = 3, 2, 6
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    W = random_psd(rng, n, 0.1)
    Wx, Wu = random_psd(rng, n, 1.0), random_psd(rng, m, 1.0)
    ref = rng.standard_normal((T + 1, n))
    X = rng.standard_normal((5, n))

    def teach(A, B, W, Wx, Wu, ref, X):
        c = apcd.lqr(A, B, W, Wx, Wu, ref)
        e = apcd.lqer(A, B, W, Wx, Wu, ref, 1e-3)
        return [c.gain, c.offset, c.value_hessian, e.gain, e.offset, c.mean_action(2, X)]

    assert_layout_free(teach, A, B, W, Wx, Wu, ref, X)


# --- nonlinear and discrete models -----------------------------------------------------


def arm_arrays(seed):
    rng = np.random.default_rng(3000 + seed)
    return {
        "links": np.array([1.0, 0.8]) + 0.1 * rng.random(2),
        "base": rng.standard_normal(2) * 0.1,
        "initial_mean": np.array([0.6, 0.9, 0.0, 0.0]),
        "initial_cov": random_psd(rng, 4, 1e-3) * 1e-2,
        "process_cov": random_psd(rng, 4, 1e-4) * 1e-3,
        "prior_S": random_psd(rng, 2, 1.0),
        "feature_cov": random_psd(rng, 2, 1e-3) * 1e-2,
        "prior_K": 0.01 * rng.standard_normal((2, 4)),
    }


@pytest.mark.parametrize("seed", range(3))
def test_planar_arm_any_layout(seed):
    T = 8
    arrays = arm_arrays(seed)
    names = list(arrays)

    def build(*a):
        return apcd.PlanarArm(horizon=T, dt=0.05, **dict(zip(names, a)))

    assert_layout_free(lambda *a: build(*a).to_json(), *arrays.values())
    arm = build(*arrays.values())
    rng = np.random.default_rng(seed)
    x, u = rng.standard_normal(4), rng.standard_normal(2)
    assert_layout_free(lambda x, u: [arm.transition(0, x, u), arm.feature(0, x, u)], x, u)
    phi = np.cumsum(arrays["initial_mean"][:2]) + 0.02 * np.arange(T + 1)[:, None]
    demos = (np.stack([np.cos(phi[:, 0]), np.sin(phi[:, 1])], axis=-1))[None].repeat(2, 0)
    demos = demos + 0.01 * rng.standard_normal(demos.shape)
    opts = {"max_iterations": 30}
    assert_layout_free(lambda d: apcd.natural(arm, d, **opts).to_json(), demos)
    assert_layout_free(lambda d: apcd.vanilla(arm, d, **opts).to_json(), demos)


def test_pendulum_any_layout():
    rng = np.random.default_rng(4)
    arrays = {
        "initial_mean": np.array([0.3, 0.0]),
        "initial_cov": random_psd(rng, 2, 1e-3) * 1e-2,
        "process_cov": random_psd(rng, 2, 1e-4) * 1e-3,
        "prior_S": np.array([[2.0]]),
        "feature_cov": random_psd(rng, 2, 1e-3) * 1e-2,
    }
    names = list(arrays)

    def build(*a):
        return apcd.Pendulum(
            horizon=5, dt=0.05, length=0.9, mass=1.3, gravity=9.81, damping=0.2,
            **dict(zip(names, a)),
        ).to_json()

    assert_layout_free(build, *arrays.values())


def random_discrete(seed):
    rng = np.random.default_rng(5000 + seed)
    X, U, Z, T = 3, 2, 4, 4

    def dist(*shape):
        a = rng.random(shape) + 0.05
        return a / a.sum(axis=-1, keepdims=True)

    tables = {
        "initial": dist(X),
        "transition": dist(X, U, X),
        "prior": dist(X, U),
        "emission": dist(X, U, Z),
    }
    demos = rng.integers(0, Z, (3, T + 1))
    demos[rng.random(demos.shape) < 0.2] = -1
    return T, tables, demos


@pytest.mark.parametrize("seed", range(4))
def test_discrete_tables_any_layout(seed):
    """The report's case: a column-major `transition` was read as another table (and
    refused as "sums to 1.3")."""
    T, tables, _ = random_discrete(seed)
    names = list(tables)
    build = lambda *a: apcd.DiscreteModel(horizon=T, **dict(zip(names, a))).to_json()  # noqa: E731
    assert_layout_free(build, *tables.values())


@pytest.mark.parametrize("seed", range(4))
def test_discrete_integer_arrays_any_layout(seed):
    T, tables, demos = random_discrete(seed)
    m = apcd.DiscreteModel(horizon=T, **tables)
    states = np.array([[0, 2], [1, 1], [2, 0]])
    actions = np.array([[1, 0], [0, 1], [1, 1]])
    int_layouts = [
        np.ascontiguousarray,
        np.asfortranarray,
        lambda a: np.ascontiguousarray(a.T).T,
        lambda a: np.ascontiguousarray(a[::-1, ::-1])[::-1, ::-1],
        lambda a: a.astype(np.int32),
        lambda a: a.astype(">i8"),
        lambda a: a.tolist(),
    ]
    ref = None
    for layout in int_layouts:
        pol = apcd.vanilla(m, layout(demos))
        got = [
            apcd.log_evidence(m, layout(demos)),
            apcd.natural(m, layout(demos)).to_json(),
            pol.to_json(),
            pol.mean_action(1, layout(states)),
            pol.log_prob(1, layout(states), layout(actions)),
            pol.sample(1, layout(states), seed=3),
        ]
        if ref is None:
            ref = got
        assert same_bytes(got, ref)


# --- masked arrays -----------------------------------------------------------------------


def test_masked_demonstrations_are_missing_entries():
    T, params, demos, _, _ = random_case(0)
    m = model_of(T, params)
    holes = np.isnan(demos)
    filled = np.where(holes, 123.0, demos)
    masked = np.ma.masked_array(filled, mask=holes)
    assert same_bytes(apcd.log_evidence(m, masked), apcd.log_evidence(m, demos))
    assert apcd.natural(m, masked).to_json() == apcd.natural(m, demos).to_json()
    # A masked array in Fortran order: the mask is honoured there too.
    masked_f = np.ma.masked_array(np.asfortranarray(filled), mask=np.asfortranarray(holes))
    assert same_bytes(apcd.log_evidence(m, masked_f), apcd.log_evidence(m, demos))


def test_masked_symbol_demonstrations_are_missing_entries():
    T, tables, demos = random_discrete(0)
    m = apcd.DiscreteModel(horizon=T, **tables)
    holes = demos < 0
    masked = np.ma.masked_array(np.where(holes, 0, demos), mask=holes)
    assert same_bytes(apcd.log_evidence(m, masked), apcd.log_evidence(m, demos))


def test_masked_arrays_are_refused_elsewhere():
    T, params, demos, X, U = random_case(1)
    masked = {k: np.ma.masked_array(v) for k, v in params.items()}
    for name in params:
        field = name.replace("_", ".") if name.startswith("initial") else name
        with pytest.raises(TypeError, match=f"{field}: a masked array"):
            model_of(T, {**params, name: masked[name]})
    pol = apcd.natural(model_of(T, params), demos)
    with pytest.raises(TypeError, match="masked array"):
        pol.mean_action(0, np.ma.masked_array(X, mask=np.zeros_like(X, dtype=bool)))
    tables = random_discrete(0)[1]
    with pytest.raises(TypeError, match="transition: a masked array"):
        apcd.DiscreteModel(horizon=3, **{**tables, "transition": np.ma.masked_array(tables["transition"])})


# --- mutation fuzz of the converters ---------------------------------------------------

DTYPES = ["<f8", ">f8", "<f4", "<f2", "<i8", ">i4", "<u1", "<i2", "?", "<c16", "O", "<U3"]


def random_view(rng, a):
    """`a` (already of some dtype) in a random memory layout."""
    choice = rng.integers(0, 5)
    if choice == 0 or a.ndim == 0:
        return a
    if choice == 1:
        return np.asfortranarray(a)
    if choice == 2:
        perm = rng.permutation(a.ndim)
        return np.ascontiguousarray(a.transpose(perm)).transpose(np.argsort(perm))
    index = tuple(slice(None, None, -1) if rng.random() < 0.5 else slice(None) for _ in a.shape)
    if choice == 3:
        return np.ascontiguousarray(a[index])[index]
    big = np.zeros(tuple(2 * s for s in a.shape), dtype=a.dtype)
    step = tuple(slice(None, None, 2) for _ in a.shape)
    big[step] = a
    return big[step]


def outcome(fn, arg):
    try:
        return ("ok", fn(arg))
    except (apcd.ModelError, TypeError, ValueError) as e:
        return (type(e).__name__, str(e))


def test_fuzz_converters_any_dtype_and_layout():
    """20 000 random arrays (0-4 dimensions of 0-4 entries, twelve dtypes, five layouts)
    through four converters (a state batch, a matrix field, a per-step field,
    demonstrations): each call gives exactly what the C-ordered copy of the same dtype gives,
    result or error message, and never another exception."""
    rng = np.random.default_rng(20261222)
    T, params, demos, _, _ = random_case(2)
    m = model_of(T, params)
    pol = apcd.natural(m, demos)
    n = m.state_dim
    targets = [
        lambda a: pol.mean_action(1, a),
        lambda a: model_of(T, {**params, "Q": a}).to_json(),
        lambda a: model_of(T, {**params, "g": apcd.per_step(a)}).to_json(),
        lambda a: apcd.log_evidence(m, a),
    ]
    shapes_near = [(4, n), (n,), (n, n), (T + 1, m.feature_dim), demos.shape]
    for i in range(20_000):
        if rng.random() < 0.5:
            shape = tuple(shapes_near[rng.integers(len(shapes_near))])
        else:
            shape = tuple(rng.integers(0, 5, rng.integers(0, 5)))
        dtype = DTYPES[rng.integers(len(DTYPES))]
        values = np.asarray(rng.standard_normal(shape) * 2)
        if dtype == "<U3":
            base = values.astype(dtype)
        elif np.dtype(dtype).kind in "iu":
            base = np.clip(values, 0 if np.dtype(dtype).kind == "u" else -3, 3).astype(dtype)
        else:
            base = values.astype(dtype)
        target = targets[i % len(targets)]
        want = outcome(target, np.asarray(base, order="C"))
        got = outcome(target, random_view(rng, base))
        assert got[0] == want[0], (i, shape, dtype, got, want)
        assert same_bytes(got[1], want[1]), (i, shape, dtype)


def test_examples_in_transposed_storage(point_mass):
    """A user's path: demonstrations saved from MATLAB as an (N, T+1, p) array and loaded
    with scipy.io.loadmat, which returns them in MATLAB's column-major order."""
    d = point_mass["demos"]
    buf = io.BytesIO()
    scipy.io.savemat(buf, {"demos": d})
    buf.seek(0)
    loaded = scipy.io.loadmat(buf)["demos"]
    assert not loaded.flags.c_contiguous
    m = point_mass["model"]
    assert apcd.natural(m, loaded).to_json() == apcd.natural(m, d).to_json()
