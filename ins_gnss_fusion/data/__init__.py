"""Datasets and their conversion: no ROS imports here.

Modules
-------
turin
    Loader of the Turin (SBG Ekinox) dataset in NaveGo's ``.mat`` format, with validation
    (``load_dataset``, ``load_gnss``, ``load_reference``, ``load_imu``), the sensor
    parameters ``EKINOX`` and the files' published checksums.
"""
from ins_gnss_fusion.data.turin import (  # noqa: F401
    EKINOX,
    DatasetError,
    EkinoxParams,
    GnssData,
    ImuData,
    Reference,
    TurinDataset,
    load_dataset,
    load_gnss,
    load_imu,
    load_imu_and_params,
    load_reference,
    sha256_file,
)
