"""Datasets and their conversion: no ROS imports here.

Modules
-------
turin
    Loader of the Turin (SBG Ekinox) dataset in NaveGo's ``.mat`` format, with validation
    (``load_dataset``, ``load_gnss``, ``load_reference``, ``load_imu``), the sensor
    parameters ``EKINOX`` and the files' published checksums.
synth, gnss_sim, outages
    IMU synthesis from a reference, simulated GNSS, outage schedules.
bag_contract
    The topics, frames and error (``BagError``) of the bags written and read here.
bag_write
    ``write_bag``: a bag of the contract from plain arrays.
turin_bag
    ``convert_dataset``: the Turin dataset as a bag.
recording
    ``import_recording``: an RTKLIB ``.pos`` file and an IMU CSV as a bag.
vehicle_sim, vehicle_bag
    A consumer car simulated along the Turin drive, and its bag.
bag_read
    ``read_bag_arrays``, ``read_custom_data``, ``iter_bag``, ``open_reader``.
bag_solution
    ``odometry_bag_to_solution``: a recorded output bag to a solution.
cdr
    CDR bytes: the one bag ``typestore()``, ``header_stamp(data)``, field arrays.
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
