"""geoloss.navigation.bags: drives written as ROS bags and read back, real-bag conventions
(topics, types, frames, md5 sums), topic auto-detection, bad files, atomic writes, poses at
image times."""

import io
import math
from types import SimpleNamespace

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from geoloss.errors import DataError
from geoloss.navigation.bags import (
    FRAMES,
    MSGTYPES,
    START_NS,
    TOPICS,
    DriveRecording,
    _decode_raw,
    from_ros,
    poses_at,
    read_drive_bag,
    to_ros,
    write_drive_bag,
)
from geoloss.navigation.robot import wrap

N = 50
#: ROS1's md5 sums of the messages (as ``rosmsg md5`` gives them): real ROS tools check these
ROS1_MD5 = {"sensor_msgs/msg/Image": "060021388200f6f0f447d0fcd9c64743",
            "sensor_msgs/msg/CompressedImage": "8f7a12909da2c9d3332d540a0977563f",
            "nav_msgs/msg/Odometry": "cd5e73d190d741a2f92e81eda573aca7",
            "tf2_msgs/msg/TFMessage": "94810edda583a504dfda3829e70d7eec",
            "sensor_msgs/msg/LaserScan": "90c7ef2dc6895d81024acba2ac42f369"}


def drive(n=N, seed=0):
    """A curving drive (0.05 m steps, turning left 0.35 rad a step, then right 0.4: the heading
    crosses ±π both ways), its drifting odometry, random 4×6 images and a scan every 10th step."""
    rng = np.random.default_rng(seed)
    times = np.arange(n) * 0.1
    turns = np.where(np.arange(n) < 30, 0.35, -0.4)
    heading = np.asarray(wrap(-2.0 + np.cumsum(turns) - turns[0]))
    steps = 0.05 * np.stack([np.sin(heading), np.cos(heading)], axis=1)
    truth = np.column_stack([np.cumsum(steps, axis=0) + [1.0, -2.0], heading])
    odom = truth + np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)
    odom[:, 2] = wrap(odom[:, 2])
    images = [rng.integers(0, 256, (4, 6, 3), dtype=np.uint8) for _ in range(n)]
    scans = [(rng.uniform(0.5, 5, 16).astype(np.float32), -0.5, 1.0 / 15) if i % 10 == 0 else None
             for i in range(n)]
    return times, truth, odom, images, scans


def assert_poses_equal(a, b, tol=1e-12):
    assert a.shape == b.shape
    assert np.abs(a[:, :2] - b[:, :2]).max() < tol
    assert np.abs(wrap(a[:, 2] - b[:, 2])).max() < tol


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    times, truth, odom, images, scans = drive()
    path = write_drive_bag(tmp_path_factory.mktemp("bag") / "drive.bag", times, truth, odom,
                           (im for im in images), scans)
    return path, (times, truth, odom, images, scans)


def test_the_heading_crosses_pi():
    heading = drive()[1][:, 2]
    jumps = np.diff(heading)[np.abs(np.diff(heading)) > math.pi]
    assert (jumps < 0).any() and (jumps > 0).any()  # through +π turning left, −π turning right


def test_a_drive_round_trips_through_a_ros1_bag(written):
    path, (times, truth, odom, images, scans) = written
    assert path.suffix == ".bag" and path.read_bytes().startswith(b"#ROSBAG V2.0\n")
    rec = read_drive_bag(path)
    assert_poses_equal(rec.odometry, odom)
    assert_poses_equal(rec.ground_truth, truth)
    assert not np.allclose(rec.odometry, rec.ground_truth)
    np.testing.assert_allclose(rec.times_s, times, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.ground_truth_times_s, times, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.image_times_s, times, rtol=0, atol=1e-9)
    assert rec.start_ns == START_NS and rec.path == path
    assert len(rec.images) == N
    assert all(a.dtype == np.uint8 and a.tobytes() == b.tobytes() and a.shape == b.shape
               for a, b in zip(rec.images, images, strict=True))
    kept = [i for i, s in enumerate(scans) if s is not None]
    np.testing.assert_allclose(rec.scan_times_s, times[kept], rtol=0, atol=1e-9)
    for got, i in zip(rec.scans, kept, strict=True):
        assert got[0].dtype == np.float32 and got[0].tobytes() == scans[i][0].tobytes()
        assert got[1:] == pytest.approx(scans[i][1:], abs=1e-7)  # float32 in the message
    assert rec.topics == {TOPICS[r]: MSGTYPES[r] for r in ("image", "odometry", "tf", "ground_truth", "scan")}
    assert rec.used == {r: TOPICS[r] for r in ("image", "odometry", "ground_truth", "scan")}
    quick = read_drive_bag(path, images=False)
    assert quick.images is None and len(quick.image_times_s) == N


def test_the_bag_has_the_turtlebot_topics_types_frames_and_ros1_md5s(written):
    path, (times, truth, odom, images, _) = written
    with AnyReader([path]) as reader:
        for c in reader.connections:
            assert c.digest == ROS1_MD5[c.msgtype], c.topic
        first, odometry = {}, []
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            first.setdefault(conn.topic, (stamp, msg))
            if conn.topic == TOPICS["odometry"]:
                odometry.append(msg)
    stamp, od = first[TOPICS["odometry"]]
    assert stamp == START_NS and od.header.stamp.sec * 10**9 + od.header.stamp.nanosec == START_NS
    assert (od.header.frame_id, od.child_frame_id) == (FRAMES["odom"], FRAMES["base"]) == ("odom", "base_footprint")
    np.testing.assert_allclose([od.pose.pose.position.x, od.pose.pose.position.y], to_ros(odom[0])[:2])
    assert first[TOPICS["ground_truth"]][1].header.frame_id == "map"
    tf = first[TOPICS["tf"]][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_footprint")
    assert tf.transform.translation.x == od.pose.pose.position.x
    assert tf.transform.rotation.z == od.pose.pose.orientation.z
    image = first[TOPICS["image"]][1]
    assert (image.encoding, image.height, image.width, image.step) == ("rgb8", 4, 6, 18)
    assert image.header.frame_id == "camera_rgb_optical_frame"
    scan = first[TOPICS["scan"]][1]
    assert scan.header.frame_id == FRAMES["scan"]
    assert scan.angle_max == pytest.approx(scan.angle_min + 15 * scan.angle_increment, abs=1e-6)
    assert len(odometry) == N and odometry[-1].header.seq > odometry[0].header.seq
    assert odometry[0].twist.twist.linear.x == 0.0  # the twist: from each step's motion
    steps = np.diff(to_ros(odom), axis=0)
    for k in (5, 20, 40):
        assert odometry[k].twist.twist.linear.x == pytest.approx(
            (steps[k - 1, 0] * math.cos(to_ros(odom[k - 1])[2]) + steps[k - 1, 1] * math.sin(to_ros(odom[k - 1])[2])) / 0.1)
        assert odometry[k].twist.twist.angular.z == pytest.approx(wrap(steps[k - 1, 2]) / 0.1)


def test_floor_and_ros_frames_convert_both_ways():
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.normal(size=(20, 2)), rng.uniform(-math.pi, math.pi, 20)])
    ros = to_ros(poses)
    assert_poses_equal(from_ros(ros[:, 0], ros[:, 1], ros[:, 2]), poses)
    assert np.allclose(ros[:, :2], poses[:, :2] * [1, -1])
    # heading π/2 moves along +x: ROS yaw 0; heading 0 moves along +z = −y_ros: yaw −π/2
    assert to_ros((1.0, 2.0, math.pi / 2)) == pytest.approx([1.0, -2.0, 0.0])
    assert to_ros((0.0, 0.0, 0.0))[2] == pytest.approx(-math.pi / 2)
    assert from_ros(0.0, 0.0, 0.0) == pytest.approx([0.0, 0.0, math.pi / 2])
    for h in rng.uniform(-math.pi, math.pi, 10):  # a step along the floor heading is along the yaw
        step = np.array([math.sin(h), math.cos(h)])
        x_ros, y_ros, yaw = to_ros((*step, h))
        assert [x_ros, y_ros] == pytest.approx([math.cos(yaw), math.sin(yaw)])


@pytest.mark.parametrize("fmt", ["ros2", "ros2-mcap"])
def test_a_drive_round_trips_through_a_rosbag2_folder(tmp_path, fmt):
    times, truth, odom, images, scans = drive(n=12)
    path = write_drive_bag(tmp_path / "drive", times, truth, odom, images, scans[:12], fmt=fmt)
    assert path.is_dir() and (path / "metadata.yaml").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["drive"]
    rec = read_drive_bag(path)
    assert_poses_equal(rec.odometry, odom)
    assert_poses_equal(rec.ground_truth, truth)
    assert all(a.tobytes() == b.tobytes() for a, b in zip(rec.images, images, strict=True))
    assert len(rec.scans) == 2 and rec.topics[TOPICS["tf"]] == MSGTYPES["tf"]


def test_the_image_topic_is_found_under_another_name(tmp_path):
    times, truth, odom, images, _ = drive(n=5)
    path = write_drive_bag(tmp_path / "d.bag", times, truth, odom, images,
                           topics={"image": "/camera/rgb/image_color", "odometry": "/mobile_base/odom"})
    rec = read_drive_bag(path)
    assert rec.used == {"image": "/camera/rgb/image_color", "odometry": "/mobile_base/odom",
                        "ground_truth": "/ground_truth"}
    assert rec.scans is None and rec.scan_times_s is None
    assert all(a.tobytes() == b.tobytes() for a, b in zip(rec.images, images, strict=True))
    with pytest.raises(DataError, match=r"d\.bag: no topic /camera/rgb/image_raw .*image_color"):
        read_drive_bag(path, image_topic="/camera/rgb/image_raw")
    with pytest.raises(DataError, match="must be sensor_msgs/msg/Image"):
        read_drive_bag(path, image_topic="/ground_truth")


def test_compressed_images_png_exact_and_jpeg_close(tmp_path):
    times, truth, odom, images, _ = drive(n=4)
    png = write_drive_bag(tmp_path / "png.bag", times, truth, odom, images, image_format="png")
    rec = read_drive_bag(png)
    assert rec.topics["/camera/rgb/image_raw/compressed"] == MSGTYPES["compressed_image"]
    assert all(a.tobytes() == b.tobytes() for a, b in zip(rec.images, images, strict=True))
    y, x = np.mgrid[0:32, 0:48]
    smooth = [np.stack([x * 5, y * 7, (x + y) * 2 + k], axis=-1).astype(np.uint8) for k in range(4)]
    jpeg = read_drive_bag(write_drive_bag(tmp_path / "jpeg.bag", times, truth, odom, smooth, image_format="jpeg"))
    assert all(a.shape == b.shape and np.abs(a.astype(int) - b).mean() < 3
               for a, b in zip(jpeg.images, smooth, strict=True))


def foreign_bag(path, rgb):
    """A bag as a real TurtleBot 2 records it (not by :func:`write_drive_bag`): depth and bgr8
    colour images, the colour as JPEG too, ``/odom`` and a Stage-like ground truth topic."""
    from PIL import Image as PILImage

    store = get_typestore(Stores.ROS1_NOETIC)
    t = store.types

    def header(k, frame):
        return t["std_msgs/msg/Header"](seq=k, stamp=t["builtin_interfaces/msg/Time"](sec=100 + k, nanosec=5),
                                        frame_id=frame)

    def odometry(k, frame, x):
        pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=2.0, z=0.0),
                                           orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        twist = t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                             angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
        return t["nav_msgs/msg/Odometry"](
            header=header(k, frame), child_frame_id="base_footprint",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))

    def image(k, encoding, data, step):
        return t["sensor_msgs/msg/Image"](header=header(k, "camera"), height=rgb.shape[0], width=rgb.shape[1],
                                          encoding=encoding, is_bigendian=0, step=step, data=data)

    jpeg = io.BytesIO()
    PILImage.fromarray(rgb).save(jpeg, format="JPEG", quality=95)
    h, w = rgb.shape[:2]
    with Ros1Writer(path) as writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=store) for topic, msgtype in [
            ("/camera/depth/image_raw", "sensor_msgs/msg/Image"),
            ("/camera/rgb/image_color/compressed", "sensor_msgs/msg/CompressedImage"),
            ("/camera/rgb/image_color", "sensor_msgs/msg/Image"),
            ("/base_pose_ground_truth", "nav_msgs/msg/Odometry"), ("/odom", "nav_msgs/msg/Odometry")]}
        for k in range(3):
            stamp = (100 + k) * 10**9 + 5
            msgs = {"/camera/depth/image_raw": image(k, "32FC1", np.zeros(h * w * 4, np.uint8), 4 * w),
                    "/camera/rgb/image_color": image(k, "bgr8", np.ascontiguousarray(rgb[..., ::-1]).reshape(-1), 3 * w),
                    "/camera/rgb/image_color/compressed": t["sensor_msgs/msg/CompressedImage"](
                        header=header(k, "camera"), format="bgr8; jpeg compressed bgr8",
                        data=np.frombuffer(jpeg.getvalue(), np.uint8)),
                    "/base_pose_ground_truth": odometry(k, "map", 1.0 + k), "/odom": odometry(k, "odom", 0.5 * k)}
            for topic, msg in msgs.items():
                writer.write(conns[topic], stamp, store.serialize_ros1(msg, conns[topic].msgtype))
    return path


def test_a_real_robots_bag_is_read_by_type_and_name(tmp_path):
    y, x = np.mgrid[0:16, 0:24]
    rgb = np.stack([x * 9, y * 13, x + y], axis=-1).astype(np.uint8)
    path = foreign_bag(tmp_path / "turtlebot.bag", rgb)
    rec = read_drive_bag(path)
    assert rec.used == {"image": "/camera/rgb/image_color", "odometry": "/odom",
                        "ground_truth": "/base_pose_ground_truth"}
    assert rec.images[0].tobytes() == rgb.tobytes()  # bgr8 → RGB
    np.testing.assert_allclose(rec.times_s, [0, 1, 2], atol=1e-9)
    assert rec.start_ns == 100 * 10**9 + 5
    assert_poses_equal(rec.odometry, from_ros([0, 0.5, 1.0], [2.0] * 3, [0.0] * 3))
    assert rec.ground_truth[:, 0] == pytest.approx([1, 2, 3]) and rec.ground_truth[0, 2] == pytest.approx(math.pi / 2)
    jpeg = read_drive_bag(path, image_topic="/camera/rgb/image_color/compressed")
    assert np.abs(jpeg.images[0].astype(int) - rgb).mean() < 4
    with pytest.raises(DataError, match=r"^\S*turtlebot\.bag: image encoding '32FC1' is not supported") as err:
        read_drive_bag(path, image_topic="/camera/depth/image_raw")
    assert "\n" not in str(err.value)
    assert read_drive_bag(path, image_topic="/camera/depth/image_raw", images=False).images is None


def test_raw_image_encodings_decode_to_rgb(tmp_path):
    rgb = np.array([[[10, 20, 30], [40, 50, 60]], [[70, 80, 90], [100, 110, 120]]], np.uint8)

    def msg(encoding, pixels, pad=2):
        h, w = pixels.shape[:2]
        rows = pixels.reshape(h, -1)
        data = np.concatenate([rows, np.zeros((h, pad), np.uint8)], axis=1)  # rows padded: step > width
        return SimpleNamespace(encoding=encoding, height=h, width=w, step=data.shape[1], data=data.reshape(-1))

    path = tmp_path / "x.bag"
    assert (_decode_raw(msg("rgb8", rgb), path) == rgb).all()
    assert (_decode_raw(msg("bgr8", rgb[..., ::-1]), path) == rgb).all()
    alpha = np.concatenate([rgb, np.full((2, 2, 1), 255, np.uint8)], axis=2)
    assert (_decode_raw(msg("rgba8", alpha), path) == rgb).all()
    assert (_decode_raw(msg("mono8", rgb[..., :1]), path) == np.repeat(rgb[..., :1], 3, axis=2)).all()
    mosaic = np.array([[[20], [10]], [[30], [40]]], np.uint8)  # GRBG: G R / B G
    assert (_decode_raw(msg("bayer_grbg8", mosaic), path) == [10, 30, 30]).all()
    with pytest.raises(DataError, match=r"x\.bag: image encoding '16UC1' is not supported"):
        _decode_raw(msg("16UC1", rgb[..., :2]), path)


def test_a_bag_without_odometry_names_what_it_has(tmp_path):
    path = tmp_path / "no_odom.bag"
    store = get_typestore(Stores.ROS1_NOETIC)
    with Ros1Writer(path) as writer:
        writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
    with pytest.raises(DataError, match=r"no_odom\.bag: no nav_msgs/msg/Odometry topic .*/chatter \(std_msgs/msg/String\)"):
        read_drive_bag(path)


@pytest.mark.parametrize("case", ["garbage", "empty", "truncated", "header_only", "missing", "suffix", "folder"])
def test_a_bad_file_gives_a_one_line_error_naming_it(tmp_path, written, case):
    good = written[0].read_bytes()
    path = tmp_path / f"{case}.bag"
    if case == "garbage":
        path.write_bytes(np.random.default_rng(2).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "truncated":
        path.write_bytes(good[:len(good) // 2])
    elif case == "header_only":
        path.write_bytes(good[:13])
    elif case == "suffix":
        path = tmp_path / "drive.dat"
        path.write_bytes(good)
    elif case == "folder":
        path = tmp_path / "folder"
        path.mkdir()
    with pytest.raises(DataError) as err:
        read_drive_bag(path)
    assert str(err.value).startswith(f"{path}: ") and "\n" not in str(err.value)
    assert err.value.path == path


def test_an_interrupted_write_leaves_nothing(tmp_path):
    times, truth, odom, images, _ = drive(n=10)

    def failing():
        yield from images[:5]
        raise RuntimeError("renderer crashed")

    target = tmp_path / "drive.bag"
    with pytest.raises(RuntimeError, match="renderer crashed"):
        write_drive_bag(target, times, truth, odom, failing())
    assert not target.exists() and list(tmp_path.iterdir()) == []
    write_drive_bag(target, times, truth, odom, images)  # a good bag, then a failed rewrite keeps it
    before = target.read_bytes()
    with pytest.raises(ValueError, match="ended after 3 of 10"):
        write_drive_bag(target, times, truth, odom, iter(images[:3]))
    assert target.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["drive.bag"]
    folder = tmp_path / "ros2"
    with pytest.raises(RuntimeError):
        write_drive_bag(folder, times, truth, odom, failing(), fmt="ros2")
    assert not folder.exists() and [p.name for p in tmp_path.iterdir()] == ["drive.bag"]


def test_bad_arguments_are_refused(tmp_path):
    times, truth, odom, images, _ = drive(n=5)
    with pytest.raises(ValueError, match=r"must end in \.bag"):
        write_drive_bag(tmp_path / "drive", times, truth, odom)
    with pytest.raises(ValueError, match="odometry: expected 5×3"):
        write_drive_bag(tmp_path / "d.bag", times, truth, odom[:4])
    with pytest.raises(ValueError, match="non-decreasing"):
        write_drive_bag(tmp_path / "d.bag", times[::-1], truth, odom)
    with pytest.raises(ValueError, match="more than the 5 images"):
        write_drive_bag(tmp_path / "d.bag", times, truth, odom, images + images)
    with pytest.raises(ValueError, match="uint8"):
        write_drive_bag(tmp_path / "d.bag", times, truth, odom, [im.astype(float) for im in images])
    assert list(tmp_path.iterdir()) == []


def test_poses_at_interpolates_across_the_pi_wrap(written):
    rec = DriveRecording(times_s=np.array([0.0, 1.0, 3.0]),
                         odometry=np.array([[0.0, 0.0, 3.0], [1.0, 2.0, -3.0], [3.0, 2.0, -2.0]]),
                         ground_truth=None, image_times_s=np.zeros(0), images=None, scans=None, topics={})
    got = poses_at(rec, [0.5, 1.0, 2.0, -1.0, 9.0], source="odometry")
    np.testing.assert_allclose(got[:, :2], [[0.5, 1.0], [1.0, 2.0], [2.0, 2.0], [0.0, 0.0], [3.0, 2.0]])
    # 3.0 → −3.0 is 0.283 rad through π, not 6 rad through 0; halfway lies at π
    assert abs(wrap(got[0, 2] - math.pi)) < 1e-12 and -math.pi < got[0, 2] <= math.pi
    assert got[2, 2] == pytest.approx(-2.5) and got[3, 2] == pytest.approx(3.0) and got[4, 2] == pytest.approx(-2.0)
    with pytest.raises(DataError, match="no ground truth"):
        poses_at(rec, [0.5])
    bag = read_drive_bag(written[0], images=False)
    assert_poses_equal(poses_at(bag, bag.image_times_s), bag.ground_truth, tol=1e-9)
    mid = poses_at(bag, bag.image_times_s[:-1] + 0.05, source="odometry")  # halfway between poses
    h = bag.odometry[:, 2]
    assert np.abs(wrap(mid[:, 2] - (h[:-1] + wrap(h[1:] - h[:-1]) / 2))).max() < 1e-9
