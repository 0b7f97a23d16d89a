"""Pickling and copying of models and policies through their file bytes.

A model or policy is pickled as the bytes of the file its ``save`` writes (the model file,
the policy file of ``apcd learn``: a ``.npz`` archive for linear-Gaussian policies, JSON for
the others) and unpickled by ``load_model`` / ``load_policy`` of those bytes, so that an
object sent to a ``ProcessPoolExecutor`` or a Dask worker is the one the command line would
read back: the same class and the same arrays, bit for bit. ``copy.copy`` and
``copy.deepcopy`` go the same way.

The readers take a path, so the bytes pass through a private temporary directory on both
sides; the cost is that of one ``save`` and one ``load_*``.

A component of a vanilla policy (``VanillaComponent``, ``DiscreteComponent``) has no file
of its own and a ``TrackingController`` has no file format: pickling one raises a
``TypeError`` that says what to pickle instead.
"""

import copyreg
import os
import tempfile

from . import _apcd


def _save_bytes(obj, suffix):
    """The bytes ``obj.save`` writes to a file named ``*suffix``."""
    with tempfile.TemporaryDirectory(prefix="apcd-pickle-") as d:
        path = os.path.join(d, "object" + suffix)
        obj.save(path)
        with open(path, "rb") as f:
            return f.read()


def _load_bytes(data, suffix, load):
    """``load(path)`` of a file named ``*suffix`` holding ``data``."""
    with tempfile.TemporaryDirectory(prefix="apcd-pickle-") as d:
        path = os.path.join(d, "object" + suffix)
        with open(path, "wb") as f:
            f.write(data)
        return load(path)


def _model_from_bytes(data):
    return _load_bytes(data, ".json", _apcd.load_model)


def _policy_from_bytes(data, suffix):
    return _load_bytes(data, suffix, _apcd.load_policy)


def _reduce_model(model):
    return _model_from_bytes, (_save_bytes(model, ".json"),)


def _reduce_policy(suffix):
    def reduce(policy):
        return _policy_from_bytes, (_save_bytes(policy, suffix), suffix)

    return reduce


def _reduce_per_step(p):
    return _apcd.per_step, (p.array,)


def _refuse(instead):
    def reduce(obj):
        raise TypeError(f"apcd.{type(obj).__name__} cannot be pickled or copied on its own; {instead}")

    return reduce


_REDUCERS = {
    _apcd.LinearGaussianModel: _reduce_model,
    _apcd.DiscreteModel: _reduce_model,
    _apcd.PlanarArm: _reduce_model,
    _apcd.Pendulum: _reduce_model,
    _apcd.SerialArm: _reduce_model,
    _apcd.NaturalPolicy: _reduce_policy(".npz"),
    _apcd.VanillaPolicy: _reduce_policy(".npz"),
    _apcd.NonlinearNaturalPolicy: _reduce_policy(".json"),
    _apcd.NonlinearVanillaPolicy: _reduce_policy(".json"),
    _apcd.DiscretePolicy: _reduce_policy(".json"),
    _apcd.PerStep: _reduce_per_step,
    _apcd.VanillaComponent: _refuse("pickle the policy it belongs to and take policy.components[i]"),
    _apcd.NonlinearVanillaComponent: _refuse(
        "pickle the policy it belongs to and take policy.components[i]"
    ),
    _apcd.DiscreteComponent: _refuse("pickle the policy it belongs to and take policy.components[i]"),
    _apcd.TrackingController: _refuse("it has no file format; pickle its arguments and call apcd.lqr/lqer again"),
}


def register():
    """Registers the reducers with ``copyreg`` (used by ``pickle`` and ``copy``)."""
    for cls, reduce in _REDUCERS.items():
        copyreg.pickle(cls, reduce)
