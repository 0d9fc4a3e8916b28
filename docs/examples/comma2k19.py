"""comma2k19's example segment through ``prepare --from pose``, ``inspect`` and ``identify``.

comma2k19 (https://github.com/commaai/comma2k19, MIT) ships one minute of a Toyota RAV4
on California's highway 280 in ``Example_1/b0c9d2329ad1606b|2018-08-02--08-34-47/40``:
numpy arrays of the CAN bus, the phone's IMU and a fused GNSS/INS/vision pose of the
camera. Every assumption this script makes is written in docs/from-your-car.md.

    python docs/examples/comma2k19.py SEGMENT_FOLDER OUT_FOLDER

It writes ``car.csv`` (the car's signals on one clock), ``road.csv`` (the road:
the drive's own smoothed path), ``torque.log`` + ``toyota.dbc`` + ``torque.toml`` (the
steering-torque frames of the raw CAN log as a candump file, decoded through the CAN
reader), ``prepared.csv`` and ``prepared.png``, and prints what ``inspect`` and
``identify`` say.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

RATE = 100.0  # Hz, the clock of the prepared log (the CAN speed's rate)
# Message 608 of opendbc's Toyota 2017 definitions (opendbc, MIT): the driver's torque on
# the steering column, in units the file does not give.
TOYOTA_DBC = """VERSION ""
BS_:
BU_: XXX
BO_ 608 STEER_TORQUE_SENSOR: 8 XXX
 SG_ STEER_TORQUE_EPS : 47|16@0- (1,0) [-32768|32767] "" XXX
 SG_ STEER_TORQUE_DRIVER : 15|16@0- (1,0) [-32768|32767] "" XXX
 SG_ STEER_ANGLE : 31|16@0- (0.0573,0) [-500|500] "" XXX
 SG_ STEER_ANGLE_INITIALIZING : 3|1@0+ (1,0) [0|1] "" XXX
 SG_ STEER_OVERRIDE : 0|1@0+ (1,0) [0|1] "" XXX
 SG_ CHECKSUM : 63|8@0+ (1,0) [0|255] "" XXX
"""
# ASSUMPTION: one unit of STEER_TORQUE_DRIVER is 0.01 N·m. Nothing in the data or in
# opendbc states it; inspect's sensor check below says whether it is plausible.
TORQUE_SCALE = 0.01


def load(folder: Path, name: str) -> np.ndarray:
    return np.load(folder / name, allow_pickle=False)


def headings(positions: np.ndarray, quaternions: np.ndarray, lat: np.ndarray,
             lon: np.ndarray) -> np.ndarray:
    """Heading of the camera's forward axis, rad from east anticlockwise (ENU)."""
    w, x, y, z = quaternions.T
    forward = np.stack([w * w + x * x - y * y - z * z, 2 * (x * y + w * z),
                        2 * (x * z - w * y)], axis=1)  # first column of the rotation
    phi, lam = np.radians(lat), np.radians(lon)
    east = np.stack([-np.sin(lam), np.cos(lam), np.zeros_like(lam)], axis=1)
    north = np.stack([-np.sin(phi) * np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi)],
                     axis=1)
    return np.unwrap(np.arctan2(np.sum(forward * north, 1), np.sum(forward * east, 1)))


def main(segment: Path, out: Path) -> None:
    import can
    from pyproj import Transformer

    from mpc_share.cli import main as cli
    from mpc_share.logs import read_log, write_log

    out.mkdir(parents=True, exist_ok=True)
    pose_t = load(segment, "global_pose/frame_times")
    positions = load(segment, "global_pose/frame_positions")
    to_geodetic = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    lon, lat, _ = to_geodetic.transform(*positions.T)
    heading = headings(positions, load(segment, "global_pose/frame_orientations"), lat, lon)
    can_dir = segment / "processed_log" / "CAN"
    speed_t, speed = load(can_dir, "speed/t"), load(can_dir, "speed/value")[:, 0]
    angle_t, angle = load(can_dir, "steering_angle/t"), load(can_dir, "steering_angle/value")
    gyro_t, gyro = (load(segment / "processed_log" / "IMU", f"gyro/{n}") for n in ("t", "value"))

    # The steering torque: raw frames of bus 0, address 608, as a candump log.
    addresses, data = load(can_dir, "raw_can/address"), load(can_dir, "raw_can/data")
    sources, times = load(can_dir, "raw_can/src"), load(can_dir, "raw_can/t")
    writer = can.CanutilsLogWriter(str(out / "torque.log"))
    for stamp, payload in zip(times[(addresses == 608) & (sources == 0)],
                              data[(addresses == 608) & (sources == 0)], strict=True):
        # numpy's fixed-width bytes drop trailing zero bytes: the frames are 8 bytes long.
        writer.on_message_received(can.Message(timestamp=float(stamp), arbitration_id=608,
                                               data=bytes(payload).ljust(8, b"\0"),
                                               is_extended_id=False))
    writer.stop()
    (out / "toyota.dbc").write_text(TOYOTA_DBC)
    (out / "torque.toml").write_text(
        'dbc = "toyota.dbc"\n[columns.gamma_d]\nmessage = "STEER_TORQUE_SENSOR"\n'
        f'signal = "STEER_TORQUE_DRIVER"\nscale = {TORQUE_SCALE}\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torque = read_log(out / "torque.log", mapping=out / "torque.toml", required=(),
                          validate=False)
    torque_t = torque["t"] + float(times[(addresses == 608) & (sources == 0)][0])

    start = max(pose_t[0], speed_t[0], angle_t[0], gyro_t[0], torque_t[0])
    stop = min(pose_t[-1], speed_t[-1], angle_t[-1], gyro_t[-1], torque_t[-1])
    t = np.arange(start, stop, 1.0 / RATE)
    # The pose is reported at the camera's 20 Hz: held between frames, as a car logs it.
    frame = np.clip(np.searchsorted(pose_t, t, side="right") - 1, 0, pose_t.size - 1)
    car = {"t": t - start, "v": np.interp(t, speed_t, speed),
           # steering-wheel angle, degrees, left positive (openpilot's convention)
           "delta_sw": np.radians(np.interp(t, angle_t, angle)),
           # IMU axes forward, right, down: the yaw rate to the left is minus the down one
           "r": -np.interp(t, gyro_t, gyro[:, 2]),
           "gamma_d": np.interp(t, torque_t, torque["gamma_d"]),
           "lat": lat[frame], "lon": lon[frame], "heading": heading[frame]}
    write_log(out / "car.csv", car)
    # ASSUMPTION: no map of the lane is available, so the road is the drive's own path,
    # smoothed over a metre of scatter: the offsets are then the car's weaving about its
    # mean path, not its position in the lane.
    import csv

    with (out / "road.csv").open("w", newline="") as handle:
        rows = csv.writer(handle)
        rows.writerow(["lat", "lon"])
        step = max(1, lat.size // 300)
        rows.writerows(zip(lat[::step], lon[::step], strict=True))
    for arguments in (
            ["prepare", str(out / "car.csv"), "--from", "pose", "--road", str(out / "road.csv"),
             "--position-sigma", "0.5", "--heading-sigma", "0.01", "--road-smoothing", "1.0",
             "--out",
             str(out / "prepared.csv"), "--plot", str(out / "prepared.png")],
            ["inspect", str(out / "prepared.csv")],
            ["identify", str(out / "prepared.csv"), "--out", str(out / "driver.json")]):
        print(f"$ mpc-share {' '.join(arguments)}", flush=True)
        print(f"(exit code {cli(arguments)})", flush=True)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__.split("\n\n")[1])
    main(Path(sys.argv[1]), Path(sys.argv[2]))
