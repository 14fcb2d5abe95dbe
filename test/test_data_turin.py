"""Tests of the Turin dataset loader on the bundled files and on malformed inputs."""
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from ins_gnss_fusion.data.turin import (
    EKINOX,
    GNSS_SHA256,
    ORIGINAL_IMU_SHA256,
    REF_SHA256,
    DatasetError,
    EkinoxParams,
    load_dataset,
    load_gnss,
    load_imu,
    load_imu_and_params,
    load_reference,
    sha256_file,
)

DATASET = Path(__file__).resolve().parents[1] / "bags" / "turin"
GNSS_PATH = DATASET / "ekinox_gnss.mat"
REF_PATH = DATASET / "ref.mat"
EARTH_RADIUS_M = 6371000.0  # a local spherical approximation is enough at the metre level


@pytest.fixture(scope="module")
def dataset():
    return load_dataset(DATASET)


def _raw_struct(path, name):
    """The struct of a .mat file as a plain dict of arrays, to modify and write back."""
    struct = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)[name]
    return {field: np.asarray(getattr(struct, field)) for field in struct._fieldnames}


def _write(tmp_path, filename, name, fields):
    path = tmp_path / filename
    scipy.io.savemat(path, {name: fields})
    return path


# --- the bundled files --------------------------------------------------------------

def test_bundled_files_are_the_published_ones(dataset):
    assert sha256_file(GNSS_PATH) == GNSS_SHA256
    assert sha256_file(REF_PATH) == REF_SHA256
    assert dataset.checksums() == {"ekinox_gnss.mat": True, "ref.mat": True}
    assert dataset.checksums_ok()
    assert (DATASET / "NOTICE.md").is_file()
    assert (DATASET / "LICENSE-LGPL-3.0.txt").is_file()


def test_gnss_counts_times_and_settings(dataset):
    gnss = dataset.gnss
    assert len(gnss) == 6295
    assert gnss.t.shape == gnss.lat.shape == gnss.lon.shape == gnss.h.shape == (6295,)
    assert gnss.vel_n.shape == (6295, 3)
    assert gnss.t[0] == pytest.approx(138001.005, abs=1e-6)
    assert gnss.t[-1] == pytest.approx(139259.8, abs=0.01)
    assert np.all(np.diff(gnss.t) > 0)
    assert gnss.freq == pytest.approx(5.0)
    np.testing.assert_allclose(np.median(np.diff(gnss.t)), 0.2, atol=1e-6)
    np.testing.assert_array_equal(gnss.lever_arm_b, [0.0, 0.0, -0.219])
    np.testing.assert_array_equal(gnss.std_pos_ned, [1.0, 1.0, 3.0])
    np.testing.assert_array_equal(gnss.std_vel_ned, [0.05, 0.05, 0.05])
    assert gnss.std_pos_ned.dtype == float
    # Turin, in radians: about 45.06 N, 7.66 E, a few hundred metres up.
    assert np.degrees(gnss.lat).mean() == pytest.approx(45.06, abs=0.05)
    assert np.degrees(gnss.lon).mean() == pytest.approx(7.65, abs=0.05)
    assert 250.0 < gnss.h.mean() < 350.0
    assert gnss.llh.shape == (6295, 3)


def test_reference_counts_and_times(dataset):
    ref = dataset.ref
    assert len(ref) == 1260
    assert ref.t.dtype == float
    assert ref.t[0] == 138001.0 and ref.t[-1] == 139260.0
    np.testing.assert_array_equal(np.diff(ref.t), 1.0)
    assert ref.vel_n.shape == (1260, 3)
    assert ref.euler.shape == (1260, 3)
    np.testing.assert_array_equal(ref.euler[:, 2], ref.yaw)
    np.testing.assert_array_equal(ref.llh[:, 0], ref.lat)
    # The first reference attitude is NaveGo's ini_align.
    np.testing.assert_allclose(ref.euler[0], EKINOX.ini_align, atol=1e-9)


def test_gnss_agrees_with_reference_to_a_few_metres(dataset):
    gnss, ref = dataset.gnss, dataset.ref
    inside = (gnss.t >= ref.t[0]) & (gnss.t <= ref.t[-1])
    assert inside.sum() == 6295
    t = gnss.t[inside]
    lat = np.interp(t, ref.t, ref.lat)
    lon = np.interp(t, ref.t, ref.lon)
    h = np.interp(t, ref.t, ref.h)
    d_north = (gnss.lat[inside] - lat) * EARTH_RADIUS_M
    d_east = (gnss.lon[inside] - lon) * EARTH_RADIUS_M * np.cos(lat)
    d_up = gnss.h[inside] - h
    horizontal_rms = np.sqrt(np.mean(d_north**2 + d_east**2))
    vertical_rms = np.sqrt(np.mean(d_up**2))
    # NOTICE.md: about 1.5 m horizontal and 2.9 m vertical RMS, GNSS about 2 m above ref.
    assert 0.5 < horizontal_rms < 3.0
    assert 1.5 < vertical_rms < 4.5
    assert 1.0 < d_up.mean() < 3.5
    # The velocities agree too (NED in both files).
    vel = np.column_stack([np.interp(t, ref.t, ref.vel_n[:, k]) for k in range(3)])
    assert np.sqrt(np.mean((gnss.vel_n[inside] - vel) ** 2)) < 0.5


def test_loaded_arrays_are_read_only(dataset):
    with pytest.raises(ValueError):
        dataset.gnss.lat[0] = 0.0
    with pytest.raises(ValueError):
        EKINOX.arw[0] = 0.0


def test_without_imu_file_the_dataset_has_no_imu_and_ekinox_params(dataset):
    assert dataset.imu is None
    assert dataset.params is EKINOX
    assert dataset.directory == DATASET


def test_ekinox_constants_are_the_notice_values():
    expected = {
        "ini_align": [0.006840084965, -0.04178758052, 1.223425086],
        "ini_align_err": [0.00872664626, 0.00872664626, 0.01745329252],
        "ab_sta": [0.0001610829102, -0.02400545846, 0.003793076128],
        "gb_sta": [-0.0002451067395, 0.0001230132793, -2.216165166e-05],
        "ab_dyn": [8.372563992e-05, 6.734755839e-05, 7.37884321e-05],
        "gb_dyn": [8.098801409e-06, 7.102175582e-06, 9.847034547e-06],
        "ab_corr": [0.5, 2.0, 1.0],
        "gb_corr": [10.0, 10.0, 10.0],
        "ab_psd": [0.0005920296775, 0.0009524383047, 0.000737884321],
        "gb_psd": [0.0002561065877, 0.0002245905118, 0.0003113905737],
        "arw": [0.0001575177769, 0.000160369576, 0.0001805521527],
        "vrw": [0.0001907273207, 0.0001880219407, 0.0001938775439],
    }
    params = EKINOX.as_dict()
    assert set(params) == set(expected)
    for name, value in expected.items():
        np.testing.assert_array_equal(params[name], value, err_msg=name)
        assert params[name].shape == (3,)
    # NOTICE.md's measured remark: psd = 10 * dyn * sqrt(corr).
    np.testing.assert_allclose(EKINOX.ab_psd, 10 * EKINOX.ab_dyn * np.sqrt(EKINOX.ab_corr),
                               rtol=1e-8)
    np.testing.assert_allclose(EKINOX.gb_psd, 10 * EKINOX.gb_dyn * np.sqrt(EKINOX.gb_corr),
                               rtol=1e-8)


def test_ekinox_params_reject_bad_values():
    with pytest.raises(ValueError, match="ab_corr"):
        EKINOX.replace(ab_corr=[0.5, 0.0, 1.0])
    with pytest.raises(ValueError, match="shape"):
        EKINOX.replace(arw=[1e-4, 1e-4])
    assert isinstance(EKINOX.replace(arw=[1e-4, 2e-4, 3e-4]), EkinoxParams)


# --- malformed inputs ---------------------------------------------------------------

def test_missing_file(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        load_reference(tmp_path / "ref.mat")
    with pytest.raises(DatasetError, match="directory not found"):
        load_dataset(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="ekinox_gnss.mat: file not found"):
        load_dataset(tmp_path)


def test_truncated_file(tmp_path):
    data = REF_PATH.read_bytes()
    path = tmp_path / "ref.mat"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="ref.mat"):
        load_reference(path)


@pytest.mark.parametrize("content", [b"", b"hello, this is text\n" * 20, b"MATLAB 5.0"])
def test_not_a_mat_file(tmp_path, content):
    path = tmp_path / "ekinox_gnss.mat"
    path.write_bytes(content)
    with pytest.raises(DatasetError, match="ekinox_gnss.mat"):
        load_gnss(path)


def test_wrong_struct(tmp_path):
    path = _write(tmp_path, "ref.mat", "something_else", {"t": [1.0, 2.0]})
    with pytest.raises(DatasetError, match="struct 'ref' not found"):
        load_reference(path)


def test_missing_field(tmp_path):
    fields = _raw_struct(GNSS_PATH, "ekinox_gnss")
    del fields["vel"]
    path = _write(tmp_path, "ekinox_gnss.mat", "ekinox_gnss", fields)
    with pytest.raises(DatasetError, match="missing field 'vel'"):
        load_gnss(path)


def test_nan_in_lat(tmp_path):
    fields = _raw_struct(GNSS_PATH, "ekinox_gnss")
    fields["lat"] = fields["lat"].copy()
    fields["lat"][100] = np.nan
    path = _write(tmp_path, "ekinox_gnss.mat", "ekinox_gnss", fields)
    with pytest.raises(DatasetError, match="'lat' has 1 non-finite"):
        load_gnss(path)


def test_lat_in_degrees(tmp_path):
    fields = _raw_struct(REF_PATH, "ref")
    fields["lat"] = np.degrees(fields["lat"])
    path = _write(tmp_path, "ref.mat", "ref", fields)
    with pytest.raises(DatasetError, match="degrees"):
        load_reference(path)


def test_lon_in_degrees(tmp_path):
    fields = _raw_struct(GNSS_PATH, "ekinox_gnss")
    fields["lon"] = np.degrees(fields["lon"])  # 7.65 deg > pi: caught; lat is still radians
    path = _write(tmp_path, "ekinox_gnss.mat", "ekinox_gnss", fields)
    with pytest.raises(DatasetError, match="'lon'.*degrees"):
        load_gnss(path)


def test_decreasing_time(tmp_path):
    fields = _raw_struct(REF_PATH, "ref")
    t = fields["t"].astype(float)
    t[500], t[501] = t[501], t[500]
    fields["t"] = t
    path = _write(tmp_path, "ref.mat", "ref", fields)
    with pytest.raises(DatasetError, match="not strictly increasing"):
        load_reference(path)


def test_inconsistent_shapes(tmp_path):
    fields = _raw_struct(REF_PATH, "ref")
    fields["vel"] = fields["vel"][:-1]
    path = _write(tmp_path, "ref.mat", "ref", fields)
    with pytest.raises(DatasetError, match=r"'vel' has shape \(1259, 3\), expected \(1260, 3\)"):
        load_reference(path)


def test_implausible_height(tmp_path):
    fields = _raw_struct(GNSS_PATH, "ekinox_gnss")
    fields["h"] = fields["h"] + 20000.0
    path = _write(tmp_path, "ekinox_gnss.mat", "ekinox_gnss", fields)
    with pytest.raises(DatasetError, match="'h' outside"):
        load_gnss(path)


# --- a NaveGo-format IMU file ---------------------------------------------------------

def _imu_fields(n=400, freq=200.0, seed=1):
    rng = np.random.default_rng(seed)
    t = 138001.0 + np.arange(n) / freq
    wb = 0.01 * rng.standard_normal((n, 3))
    fb = np.array([0.0, 0.0, -9.80]) + 0.05 * rng.standard_normal((n, 3))
    return {"t": t, "wb": wb, "fb": fb, "freq": freq,
            "arw": np.array([1e-4, 2e-4, 3e-4]), "gb_corr": np.array([20.0, 30.0, 40.0])}


def test_navego_imu_file_loads(tmp_path):
    fields = _imu_fields()
    path = _write(tmp_path, "ekinox_imu.mat", "ekinox_imu", fields)
    imu, params = load_imu_and_params(path)
    assert imu.synthesized is False
    assert imu.original is False
    assert imu.sha256 == sha256_file(path) != ORIGINAL_IMU_SHA256
    assert imu.source == str(path)
    assert imu.freq == 200.0
    np.testing.assert_array_equal(imu.t, fields["t"])
    np.testing.assert_array_equal(imu.gyro, fields["wb"])
    np.testing.assert_array_equal(imu.accel, fields["fb"])
    # Parameters present in the file win; the others are EKINOX's.
    np.testing.assert_array_equal(params.arw, [1e-4, 2e-4, 3e-4])
    np.testing.assert_array_equal(params.gb_corr, [20.0, 30.0, 40.0])
    np.testing.assert_array_equal(params.vrw, EKINOX.vrw)
    np.testing.assert_array_equal(params.ab_sta, EKINOX.ab_sta)

    assert load_imu(path).gyro.shape == (400, 3)
    ds = load_dataset(DATASET, imu_path=path)
    assert ds.imu is not None and ds.imu.original is False
    np.testing.assert_array_equal(ds.params.arw, [1e-4, 2e-4, 3e-4])
    assert ds.checksums() == {"ekinox_gnss.mat": True, "ref.mat": True,
                              "ekinox_imu.mat": False}


@pytest.mark.parametrize("change, message", [
    ({"wb": np.full((400, 3), 60.0)}, "'wb' reaches"),
    ({"fb": np.full((400, 3), 600.0)}, "'fb' reaches"),
    ({"freq": 0.0}, "'freq' must be positive"),
    ({"fb": np.zeros((400, 2))}, r"'fb' has shape \(400, 2\)"),
    ({"gb_corr": np.array([10.0, -1.0, 10.0])}, "gb_corr must be > 0"),
    ({"t": np.zeros(400)}, "not strictly increasing"),
])
def test_bad_imu_file(tmp_path, change, message):
    fields = {**_imu_fields(), **change}
    path = _write(tmp_path, "ekinox_imu.mat", "ekinox_imu", fields)
    with pytest.raises(DatasetError, match=message):
        load_imu(path)
