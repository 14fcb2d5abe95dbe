"""``convert``: the Turin dataset or a user's recording into a bag of the contract."""
import sys
from pathlib import Path

from ..data.bag_contract import BagError
from ..data.turin_bag import convert_dataset
from ..data.recording import import_recording
from .errors import UsageError
from .progress import Progress
from .turin_run import imu_source, load_turin


def _check_out(out, force):
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UsageError(f"--out {out}: exists and is not empty (use --force to overwrite)")
    return out


def convert_turin(dataset_dir, out, *, imu_file=None, storage="mcap", seed=0, duration=None,
                  force=False):
    """The Turin dataset at ``dataset_dir`` into the bag ``out``.

    For ``convert`` and ``demo``. ``imu_file``: a NaveGo-format IMU file, else the IMU is
    synthesized with ``seed``; ``duration``: only the first seconds of the drive. Returns the
    BagWriteResult.
    """
    if duration is not None and not duration > 0:
        raise UsageError("--duration must be positive (s)")
    out = _check_out(out, force)
    dataset = load_turin(dataset_dir, imu_file)
    imu, synth = imu_source(dataset, "ekinox", seed)
    print(f"IMU: {imu.source}", file=sys.stderr)
    try:
        return convert_dataset(dataset, imu, synth.truth if synth is not None else None, out,
                               storage=storage, seed=seed if synth else None,
                               duration=duration, progress=Progress("convert"), force=force)
    except BagError as exc:
        raise UsageError(str(exc)) from None


def convert_recording(pos_file, imu_csv, columns, out, *, storage="mcap", force=False,
                      wheel_csv=None, wheel_columns=None):
    """An RTKLIB ``.pos`` file and an IMU CSV (and a wheel odometry CSV) into ``out``.

    ``columns`` is the CSV's column map, a file (``wheel_columns`` the wheel file's). Returns
    the BagWriteResult.
    """
    if not (pos_file and imu_csv and columns):
        raise UsageError("importing a recording needs --pos, --imu-csv and --imu-columns")
    try:
        return import_recording(pos_file, imu_csv, columns, out, storage=storage,
                                progress=Progress("convert"), force=force,
                                wheel_csv=wheel_csv, wheel_columns=wheel_columns)
    except (BagError, ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
