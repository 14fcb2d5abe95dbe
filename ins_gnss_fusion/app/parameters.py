"""The parameters of a command: profiles and the user's files, layered.

A command's ``--params`` takes one file or a comma-separated list of them (a vehicle
profile, then a ``calibrate`` file per drive, ...): later files override earlier ones, key
by key, as ROS 2's repeated ``--params-file`` does (:func:`load_layered`).
"""
import os

from .. import config
from ..profiles.turin import turin_aids_parameters, turin_parameters
from .errors import UsageError

#: the IMU file field (NaveGo format) each parameter of the Turin profile comes from
FILE_FIELDS = {"initial_state.att_std": "ini_align_err", "imu.gyro_arw": "arw",
               "imu.accel_vrw": "vrw", "imu.gyro_gm_std": "gb_dyn",
               "imu.accel_gm_std": "ab_dyn", "imu.gyro_gm_tau": "gb_corr",
               "imu.accel_gm_tau": "ab_corr", "imu.gyro_bias": "gb_sta",
               "imu.accel_bias": "ab_sta"}
#: what the filter's covariance needs of the profile; a pure-inertial run needs none of it
COVARIANCE_ONLY = ("initial_state.att_std",)


def params_paths(spec):
    """The files of a ``--params`` value: a path, a comma-separated list or a sequence."""
    if spec is None:
        return []
    if isinstance(spec, os.PathLike):
        spec = os.fspath(spec)
    parts = spec.split(",") if isinstance(spec, str) else list(spec)
    paths = [str(p).strip() for p in parts if str(p).strip()]
    if isinstance(spec, str) and len(paths) != len(parts):
        raise ValueError(f"--params {spec}: an empty name in the list")
    return paths


def load_layered(spec) -> dict:
    """The values of the files of ``spec``, each over the ones before it.

    The files as :func:`params_paths` gives them; not yet validated. ValueError names the file
    at fault.
    """
    values = {}
    for path in params_paths(spec):
        values.update(config.load_params_file(path))
    return values


def run_parameters(spec=None, dataset=None, *, error_free=False, ins_only=False, aids=False,
                   overrides=None):
    """The validated parameters of a run: profile, the user's files, then overrides.

    The Turin profile when the run is on the Turin dataset (the Ekinox figures of its IMU file
    when one is given), the user's files of ``spec`` over them, then ``overrides``. ``aids``:
    ZUPT, ZARU and NHC on (on Turin its aids profile). UsageError for a file or value that
    cannot be used.

    A figure of the IMU file the filter cannot use is refused in one line naming the file's
    field; with ``ins_only`` (no GNSS: the covariance only gives the sigma columns) an
    unusable initial attitude sigma is replaced by the default.
    """
    values = {}
    if dataset is not None:
        profile = turin_aids_parameters if aids else turin_parameters
        values.update(profile(dataset.params) if dataset.imu is not None else profile())
        if error_free and dataset.imu is None:
            # an error-free synthesized IMU has no static bias to remove
            values.update({"imu.gyro_bias": [0.0] * 3, "imu.accel_bias": [0.0] * 3})
        if ins_only:
            for key in COVARIANCE_ONLY:
                if min(values.get(key, [1.0])) <= 0.0:
                    del values[key]
    try:
        user = load_layered(spec)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    values.update(user)
    if aids:
        values.update({"aids.zupt": True, "aids.zaru": True, "aids.nhc": True})
    values.update(overrides or {})
    try:
        return config.validate(values)
    except ValueError as exc:
        msg = str(exc)
        name = msg.split(":", 1)[0]
        if dataset is not None and dataset.imu is not None and name in FILE_FIELDS and \
                name not in user:
            raise UsageError(f"{dataset.imu.source}: field '{FILE_FIELDS[name]}' gives "
                             f"{msg} (the filter needs it; --ins-only runs without)") from None
        raise UsageError(f"{spec or 'parameters'}: {msg}") from None
