"""Message logs through the column mapping: a ROS 2 bag, an MCAP file and a CAN log + DBC,
written here from a simulated drive, give the identification of the same drive's CSV."""

import math

import numpy as np
import pytest

from mpc_share.identification import identify
from mpc_share.logs import LogError, read_log, write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate

pytest.importorskip("rosbags")
pytest.importorskip("mcap")
pytest.importorskip("cantools")
pytestmark = pytest.mark.slow

# Topic and field of each column: speed and steering in one message, the angles in
# another (a nested field), the torques as plain numbers; delta_sw in degrees.
TOPICS = {"v": ("/vehicle/twist", "Vector3", "x"),
          "delta_sw": ("/vehicle/twist", "Vector3", "y"),
          "theta_near": ("/driver/angles", "Vector3Stamped", "vector.x"),
          "theta_far": ("/driver/angles", "Vector3Stamped", "vector.y"),
          "gamma_s": ("/steering/aligning", "Float64", "data"),
          "gamma_d": ("/steering/driver", "Float64", "data")}

DBC = """VERSION ""
BS_:
BU_: CAR
BO_ 256 MOTION: 8 CAR
 SG_ Speed : 0|32@1- (1e-05,0) [-20000|20000] "km/h" Vector__XXX
 SG_ SteeringAngle : 32|32@1- (1e-06,0) [-2000|2000] "rad" Vector__XXX
BO_ 257 ANGLES: 8 CAR
 SG_ NearAngle : 0|32@1- (1e-07,0) [-200|200] "rad" Vector__XXX
 SG_ FarAngle : 32|32@1- (1e-07,0) [-200|200] "rad" Vector__XXX
BO_ 258 TORQUES: 8 CAR
 SG_ AligningTorque : 0|32@1- (1e-06,0) [-2000|2000] "Nm" Vector__XXX
 SG_ DriverTorque : 32|32@1- (1e-06,0) [-2000|2000] "Nm" Vector__XXX
"""
SIGNALS = {"v": ("MOTION", "Speed"), "delta_sw": ("MOTION", "SteeringAngle"),
           "theta_near": ("ANGLES", "NearAngle"), "theta_far": ("ANGLES", "FarAngle"),
           "gamma_s": ("TORQUES", "AligningTorque"), "gamma_d": ("TORQUES", "DriverTorque")}
COLUMNS = tuple(TOPICS)


@pytest.fixture(scope="module")
def drive():
    # Long enough (about a minute, 40–90 km/h) for a well-conditioned fit: on a short
    # log the estimates drift along the data's flat directions with the last digit.
    track, vehicle = load_track("meander"), load_vehicle()
    profile = ([0.0, 20.0, 40.0, 60.0], [11.0, 25.0, 11.0, 25.0])
    log = simulate(track, vehicle, load_driver("paper:S1"), profile, s_end=1100.0,
                   motor_noise=0.5, measurement_noise=0.01, seed=4).log
    return {name: log[name] for name in ("t", *COLUMNS)}, vehicle


def _messages(log, typestore):
    """(topic, time ns, message type, message) of every sample."""
    types = typestore.types
    for i, time in enumerate(log["t"]):
        stamp = int(round(time * 1e9))
        yield ("/vehicle/twist", stamp, "geometry_msgs/msg/Vector3",
               types["geometry_msgs/msg/Vector3"](x=log["v"][i],
                                                  y=math.degrees(log["delta_sw"][i]), z=0.0))
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=stamp // 10**9,
                                                       nanosec=stamp % 10**9), frame_id="")
        vector = types["geometry_msgs/msg/Vector3"](x=log["theta_near"][i],
                                                    y=log["theta_far"][i], z=0.0)
        yield ("/driver/angles", stamp, "geometry_msgs/msg/Vector3Stamped",
               types["geometry_msgs/msg/Vector3Stamped"](header=header, vector=vector))
        for topic, name in (("/steering/aligning", "gamma_s"), ("/steering/driver", "gamma_d")):
            yield topic, stamp, "std_msgs/msg/Float64", types["std_msgs/msg/Float64"](
                data=log[name][i])


def _topic_mapping(path):
    lines = []
    for name, (topic, _, field) in TOPICS.items():
        unit = '\nunit = "deg"' if name == "delta_sw" else ""
        lines.append(f'[columns.{name}]\ntopic = "{topic}"\nfield = "{field}"{unit}\n')
    path.write_text("\n".join(lines))
    return path


def _write_bag(path, log):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.LATEST)
    with Writer(path, version=9) as writer:
        connections = {}
        for topic, stamp, msgtype, message in _messages(log, typestore):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=typestore)
            writer.write(connections[topic], stamp, typestore.serialize_cdr(message, msgtype))


def _write_mcap(path, log):
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.LATEST)
    definitions = {"geometry_msgs/msg/Vector3": b"float64 x\nfloat64 y\nfloat64 z\n",
                   "std_msgs/msg/Float64": b"float64 data\n",
                   # Vector3Stamped is left to the reader's store of standard messages.
                   "geometry_msgs/msg/Vector3Stamped": b""}
    with path.open("wb") as handle:
        writer = Writer(handle)
        writer.start()
        channels = {}
        for topic, stamp, msgtype, message in _messages(log, typestore):
            if topic not in channels:
                schema = writer.register_schema(name=msgtype, encoding="ros2msg",
                                                data=definitions[msgtype])
                channels[topic] = writer.register_channel(topic=topic, message_encoding="cdr",
                                                          schema_id=schema)
            writer.add_message(channels[topic], log_time=stamp, publish_time=stamp,
                               data=bytes(typestore.serialize_cdr(message, msgtype)))
        writer.finish()


def _write_can(path, dbc_path, log):
    import can
    import cantools

    dbc_path.write_text(DBC)
    database = cantools.database.load_file(str(dbc_path))
    values = dict(log, v=log["v"] * 3.6)  # the CAN bus carries km/h
    writer = can.CanutilsLogWriter(str(path))
    for i, time in enumerate(log["t"]):
        for message in database.messages:
            data = {signal.name: next(values[name][i] for name, (msg, sig) in SIGNALS.items()
                                      if msg == message.name and sig == signal.name)
                    for signal in message.signals}
            writer.on_message_received(can.Message(
                timestamp=float(time), arbitration_id=message.frame_id,
                data=message.encode(data), is_extended_id=False))
    writer.stop()


def _can_mapping(path):
    lines = ['dbc = "vehicle.dbc"\n']
    for name, (message, signal) in SIGNALS.items():
        unit = '\nunit = "km/h"' if name == "v" else ""
        lines.append(f'[columns.{name}]\nmessage = "{message}"\nsignal = "{signal}"{unit}\n')
    path.write_text("\n".join(lines))
    return path


def test_message_logs_identify_like_the_csv(drive, tmp_path):
    log, vehicle = drive
    write_log(tmp_path / "drive.csv", log)
    _write_bag(tmp_path / "bag", log)
    _write_mcap(tmp_path / "drive.mcap", log)
    _write_can(tmp_path / "drive.log", tmp_path / "vehicle.dbc", log)
    topics = _topic_mapping(tmp_path / "topics.toml")
    sources = {"csv": (tmp_path / "drive.csv", None),
               "ros2 bag": (tmp_path / "bag", topics),
               "mcap": (tmp_path / "drive.mcap", topics),
               "can": (tmp_path / "drive.log", _can_mapping(tmp_path / "can.toml"))}
    logs = {name: read_log(path, mapping=mapping) for name, (path, mapping) in sources.items()}
    reference = logs["csv"]
    for name, read in logs.items():
        assert read["t"].size == reference["t"].size, name
        # The clock starts at 0 at the first message; the CSV keeps the simulator's times.
        np.testing.assert_allclose(read["t"], reference["t"] - reference["t"][0], atol=1e-6)
        for column in COLUMNS:  # CAN quantises (1e-7 rad, 1e-6 N·m, 1e-5 km/h)
            np.testing.assert_allclose(read[column], reference[column], atol=2e-5, rtol=0,
                                       err_msg=f"{name}: {column}")
    fits = {name: identify(read, vehicle) for name, read in logs.items()}
    for name, fit in fits.items():
        for parameter, estimate in fit.params.items():
            expected = fits["csv"].params[parameter].value
            assert estimate.value == pytest.approx(expected, rel=2e-3, abs=1e-4), \
                f"{name}: {parameter}"


def test_message_log_needs_its_mapping(drive, tmp_path):
    log, _ = drive
    _write_mcap(tmp_path / "drive.mcap", log)
    with pytest.raises(LogError, match="topic and field"):
        read_log(tmp_path / "drive.mcap")
    mapping = tmp_path / "bad.toml"
    mapping.write_text('[columns.v]\ntopic = "/no/such"\nfield = "x"\n')
    with pytest.raises(LogError, match="no messages on topic"):
        read_log(tmp_path / "drive.mcap", mapping=mapping, required=())
    mapping.write_text('[columns.v]\nmessage = "MOTION"\nsignal = "Speed"\n')
    with pytest.raises(LogError, match="need a top-level dbc"):
        read_log(tmp_path / "drive.mcap", mapping=mapping, required=())
