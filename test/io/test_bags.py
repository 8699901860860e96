"""Tests of bag reading and writing: round trips in three formats, errors, bad input, outputs."""

import math

import numpy as np
import pytest

from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.engine import NavigationEngine
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    NavMode,
    NavSolution,
    ReferencePose,
    SpeedSample,
    TemperatureSample,
    TIE_RANK,
)
from riss_kfpci.io import bags
from riss_kfpci.io.converters import navsatfix_to_reference, odometry_to_heading
from riss_kfpci.io.messages import (
    fix_spec,
    gyro_spec,
    reference_fix_spec,
    reference_odometry_spec,
    speed_spec,
)
from riss_kfpci.io.msgtypes import (
    NAV_SAT_FIX,
    ODOMETRY,
    TWIST_STAMPED,
    TWIST_WITH_COVARIANCE_STAMPED,
)

T0_NS = 1_214_244_928_000_000_000
LAT0 = math.radians(44.2325)
LON0 = math.radians(-76.4665)
FORMATS = [(bags.BagFormat.MCAP, 'in_mcap'), (bags.BagFormat.SQLITE3, 'in_sqlite3'),
           (bags.BagFormat.ROS1, 'in.bag')]


def ns(t_s: float) -> int:
    return T0_NS + int(round(t_s * 1e9))


def in_stamp_order(samples):
    """What the stamp-order buffer makes of them: by stamp, ties in samples.TIE_RANK order."""
    return sorted(samples, key=lambda s: (s.stamp_ns, TIE_RANK[type(s)]))


def make_samples(duration_s: int = 5, seed: int = 1):
    rng = np.random.default_rng(seed)
    samples = [GyroSample(ns(0.1 * k), float(rng.normal(0.0, 0.1)))
               for k in range(10 * duration_s)]
    for k in range(duration_s):
        samples.append(SpeedSample(ns(k), float(rng.uniform(0, 15))))
        samples.append(GnssFix(ns(k), LAT0 + rng.normal(0, 1e-5), LON0 + rng.normal(0, 1e-5),
                               74.0 + k, 0, 1.0 + 0.1 * k, 2.0 + 0.1 * k))
        samples.append(GnssVelocity(ns(k), float(rng.normal()), float(rng.normal()), 0.08))
    return in_stamp_order(samples)


def make_references(duration_s: int = 5):
    return [ReferencePose(ns(k), LAT0 + 1e-6 * k, LON0 - 2e-6 * k, 74.0, math.radians(10.0 * k))
            for k in range(duration_s)]


def assert_same_samples(read, written):
    assert len(read) == len(written)
    for a, b in zip(read, written):
        assert type(a) is type(b) and a.stamp_ns == b.stamp_ns
        if isinstance(a, GnssFix):
            assert (a.lat_rad, a.lon_rad) == pytest.approx((b.lat_rad, b.lon_rad), abs=1e-15)
            assert (a.alt_m, a.status, a.std_east_m, a.std_north_m) == (
                b.alt_m, b.status, b.std_east_m, b.std_north_m)
        else:
            assert a == b


@pytest.mark.parametrize('storage,name', FORMATS)
def test_round_trip_in_each_format(tmp_path, storage, name):
    samples, references = make_samples(), make_references()
    counts = bags.write_samples_bag(tmp_path / name, samples, references, storage=storage)
    assert counts == {'/imu/data': 50, '/vehicle/speed': 5, '/gps/fix': 5, '/gps/vel': 5,
                      '/reference/fix': 5, '/reference/odometry': 5}
    data = bags.read_bag(tmp_path / name)
    assert_same_samples(in_stamp_order(data.samples), samples)  # a storage may order ties
    assert data.start_ns == T0_NS and data.end_ns == ns(4.9)
    assert data.topic_types['/vehicle/speed'] == TWIST_STAMPED
    assert data.message_counts['/imu/data'] == 50
    assert len(data.reference) == 5
    for got, ref in zip(data.reference, references):
        assert got.stamp_ns == ref.stamp_ns
        assert (got.lat_rad, got.lon_rad) == pytest.approx((ref.lat_rad, ref.lon_rad),
                                                           abs=1e-15)
        assert math.remainder(got.azimuth_rad - ref.azimuth_rad, 2 * math.pi) == pytest.approx(
            0.0, abs=1e-12)


def test_bag_storage_file_path_is_accepted(tmp_path):
    bags.write_samples_bag(tmp_path / 'b', make_samples())
    storage_file = next((tmp_path / 'b').glob('*.mcap'))
    assert len(bags.read_bag(storage_file).samples) == 65


@pytest.mark.parametrize('storage,suffix', [(bags.BagFormat.MCAP, '.mcap'),
                                            (bags.BagFormat.SQLITE3, '.db3')])
def test_a_storage_file_without_its_metadata_is_read_alone(tmp_path, storage, suffix):
    """An .mcap or .db3 passed on without its metadata.yaml (as ros2 bag reads it)."""
    samples = make_samples()
    bags.write_samples_bag(tmp_path / 'b', samples, storage=storage)
    alone = tmp_path / 'alone' / f'drive{suffix}'
    alone.parent.mkdir()
    next((tmp_path / 'b').glob(f'*{suffix}')).rename(alone)
    data = bags.read_bag(alone)
    assert_same_samples(in_stamp_order(data.samples), samples)
    assert bags.InputBag(alone).first_stamp_ns() == T0_NS
    (tmp_path / 'alone' / 'notes.txt').write_text('x')
    with pytest.raises(bags.BagError, match='storage file'):
        bags.read_bag(tmp_path / 'alone' / 'notes.txt')


@pytest.mark.parametrize('speed_type', [TWIST_WITH_COVARIANCE_STAMPED, ODOMETRY])
def test_speed_and_velocity_types_are_detected(tmp_path, speed_type):
    samples = make_samples()
    bags.write_samples_bag(tmp_path / 'b', samples, speed_msgtype=speed_type,
                           gps_vel_msgtype=TWIST_STAMPED)
    data = bags.read_bag(tmp_path / 'b')
    assert data.topic_types['/vehicle/speed'] == speed_type
    assert data.topic_types['/gps/vel'] == TWIST_STAMPED
    speeds = [s for s in data.samples if isinstance(s, SpeedSample)]
    assert speeds == [s for s in samples if isinstance(s, SpeedSample)]
    velocities = [s for s in data.samples if isinstance(s, GnssVelocity)]
    assert all(math.isnan(v.std_mps) for v in velocities) and len(velocities) == 5


def test_custom_topic_names(tmp_path):
    topics = bags.TopicNames(imu='/ins/imu', speed='/obd/speed', gps_fix='/fix')
    bags.write_samples_bag(tmp_path / 'b', make_samples(), topics=topics)
    assert len(bags.read_bag(tmp_path / 'b', topics).samples) == 65
    with pytest.raises(bags.BagError, match="no imu topic '/imu/data'"):
        bags.read_bag(tmp_path / 'b')


def test_missing_topic_error_lists_available_topics(tmp_path):
    samples = [s for s in make_samples() if not isinstance(s, SpeedSample)]
    bags.write_samples_bag(tmp_path / 'b', samples)
    with pytest.raises(bags.BagError) as err:
        bags.read_bag(tmp_path / 'b')
    text = str(err.value)
    assert "no speed topic '/vehicle/speed'" in text
    assert '/imu/data [sensor_msgs/msg/Imu]' in text
    assert '/gps/fix [sensor_msgs/msg/NavSatFix]' in text


def test_the_imu_temperature_round_trips_on_its_topic(tmp_path):
    temperatures = [TemperatureSample(ns(k + 0.55), 24.0 + 0.125 * k) for k in range(4)]
    samples = in_stamp_order(make_samples() + temperatures)
    bags.write_samples_bag(tmp_path / 'b', samples)
    data = bags.read_bag(tmp_path / 'b')
    assert data.topic_types['/imu/temperature'] == 'sensor_msgs/msg/Temperature'
    assert_same_samples(data.samples, samples)
    renamed = bags.TopicNames(temperature='/sensors/imu_temp')
    bags.write_samples_bag(tmp_path / 'c', samples, topics=renamed)
    assert_same_samples(bags.read_bag(tmp_path / 'c', renamed).samples, samples)


def test_optional_topics_may_be_missing(tmp_path):
    samples = [s for s in make_samples() if not isinstance(s, GnssVelocity)]
    bags.write_samples_bag(tmp_path / 'b', samples)
    data = bags.read_bag(tmp_path / 'b')
    assert data.reference == [] and '/gps/vel' not in data.topic_types
    assert_same_samples(data.samples, samples)


def test_unsupported_required_type_is_an_error(tmp_path):
    records = [bags.BagRecord('/vehicle/speed', gyro_spec(GyroSample(ns(0), 0.0)), ns(0))]
    records += [r for r in bags.sample_records(make_samples()) if r.topic != '/vehicle/speed']
    bags.write_records(tmp_path / 'b', sorted(records, key=lambda r: r.log_time_ns))
    with pytest.raises(bags.BagError, match='sensor_msgs/msg/Imu.*is not supported'):
        bags.read_bag(tmp_path / 'b')


@pytest.mark.parametrize('make_path', [
    lambda tmp: tmp / 'nowhere',
    lambda tmp: tmp,
    lambda tmp: (tmp / 'metadata.yaml').write_text('not: [a bag') and tmp,
    lambda tmp: (tmp / 'x.bag').write_bytes(b'#ROSBAG V2.0\ngarbage') and tmp / 'x.bag',
])
def test_unreadable_paths_raise_bag_error(tmp_path, make_path):
    with pytest.raises(bags.BagError, match=str(tmp_path)):
        bags.read_bag(make_path(tmp_path))


def test_non_finite_samples_reach_the_engine_which_names_them(tmp_path):
    """As over DDS: the bag reader passes everything on, the engine's input gate rejects."""
    samples = make_samples()
    bad = [GyroSample(ns(0.05), math.nan), SpeedSample(ns(0.5), math.inf),
           GnssFix(ns(0.5), math.nan, LON0, 70.0), GnssVelocity(ns(0.5), 1.0, -math.inf),
           GyroSample(ns(0.15), -math.inf)]
    bags.write_samples_bag(tmp_path / 'b', samples + bad)
    data = bags.read_bag(tmp_path / 'b')
    assert len(data.samples) == len(samples) + len(bad)
    engine = NavigationEngine()
    for sample in data.samples:
        engine.process(sample)
    counts = engine.status().counts
    assert {name: counts.get(name) for name in ('non_finite_gyro', 'non_finite_speed',
                                                'non_finite_fix', 'non_finite_velocity')} == {
        'non_finite_gyro': 2, 'non_finite_speed': 1, 'non_finite_fix': 1,
        'non_finite_velocity': 1}


def test_unknown_altitude_is_kept(tmp_path):
    samples = make_samples()
    first = next(i for i, s in enumerate(samples) if isinstance(s, GnssFix))
    samples[first] = GnssFix(samples[first].stamp_ns, LAT0, LON0, math.nan)
    bags.write_samples_bag(tmp_path / 'b', samples)
    fixes = [s for s in bags.read_bag(tmp_path / 'b').samples if isinstance(s, GnssFix)]
    assert len(fixes) == 5 and math.isnan(fixes[0].alt_m)


def test_non_monotonic_stamps_come_in_bag_order_and_the_engine_names_them(tmp_path):
    gyro_stamps_s = [0.0, 0.1, 0.2, 0.2, 0.15, 0.3]
    records = [bags.BagRecord('/imu/data', gyro_spec(GyroSample(ns(t), float(i))),
                              ns(0.01 * i))
               for i, t in enumerate(gyro_stamps_s)]
    records += [bags.BagRecord('/vehicle/speed', speed_spec(SpeedSample(ns(t), 1.0)),
                               ns(t)) for t in (0.0, 0.1)]
    records += [bags.BagRecord('/gps/fix', fix_spec(GnssFix(ns(0.05), LAT0, LON0, 0.0)),
                               ns(0.05))]
    bags.write_records(tmp_path / 'b', sorted(records, key=lambda r: r.log_time_ns))
    data = bags.read_bag(tmp_path / 'b')
    gyro = [s for s in data.samples if isinstance(s, GyroSample)]
    assert [s.rate_z_radps for s in gyro] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    assert data.message_counts['/imu/data'] == 6
    engine = NavigationEngine()
    for sample in data.samples:
        engine.process(sample)
    counts = engine.status().counts
    assert (counts['duplicate_gyro'], counts['out_of_order_gyro']) == (1, 1)


def test_samples_come_in_log_time_order(tmp_path):
    """The order a subscriber gets them in (here each message logged 50 ms after its stamp)."""
    samples = make_samples()
    late_fixes = [bags.BagRecord(r.topic, r.spec, r.log_time_ns + (
        50_000_000 if r.topic == '/gps/fix' else 0)) for r in bags.sample_records(samples)]
    bags.write_records(tmp_path / 'b', sorted(late_fixes, key=lambda r: r.log_time_ns))
    data = bags.read_bag(tmp_path / 'b')
    at_1s = [type(s) for s in data.samples if s.stamp_ns == ns(1.0)]
    assert at_1s == [GyroSample, SpeedSample, GnssVelocity, GnssFix]  # the fix came late
    assert_same_samples(in_stamp_order(data.samples), samples)


@pytest.mark.parametrize('storage,name', FORMATS)
def test_first_stamp_is_the_earliest_input_stamp_wherever_it_was_logged(tmp_path, storage,
                                                                       name):
    """A GPS fix stamped before the first gyro sample, logged after it (receiver latency)."""
    samples = make_samples()
    records = [bags.BagRecord(r.topic, r.spec, r.log_time_ns + 10_000_000)
               for r in bags.sample_records(samples)]
    early = GnssFix(T0_NS - 300_000_000, LAT0, LON0, 74.0)
    records.append(bags.BagRecord('/gps/fix', fix_spec(early), T0_NS + 20_000_000))
    references = [ReferencePose(T0_NS - 900_000_000, LAT0, LON0, 74.0, 0.0)]  # not an input
    records += bags.reference_records(references)
    bags.write_records(tmp_path / name, sorted(records, key=lambda r: r.log_time_ns), storage)
    bag = bags.InputBag(tmp_path / name)
    assert next(bag.samples()).stamp_ns == T0_NS  # the early fix comes later
    assert bag.first_stamp_ns() == min(s.stamp_ns for s in bag.samples()) == early.stamp_ns
    zero = bags.BagRecord('/imu/data', gyro_spec(GyroSample(0, 0.0)), T0_NS + 30_000_000)
    glitch = tmp_path / f'glitch_{name}'
    bags.write_records(glitch, sorted(records + [zero], key=lambda r: r.log_time_ns), storage)
    glitched = bags.InputBag(glitch)  # a driver's message before its time sync
    assert glitched.first_stamp_ns() == bags.read_bag(glitch).start_ns == early.stamp_ns


def test_reference_heading_merge_tolerance(tmp_path):
    refs = make_references()
    records = [bags.BagRecord('/reference/fix', reference_fix_spec(r), r.stamp_ns)
               for r in refs]
    datum = LocalTangentPlane(LAT0, LON0)
    offsets_ms = [0, 30, -49, 60, -200]
    for ref, offset in zip(refs, offsets_ms):
        shifted = ReferencePose(ref.stamp_ns + offset * 1_000_000, ref.lat_rad, ref.lon_rad,
                                ref.alt_m, ref.azimuth_rad)
        records.append(bags.BagRecord('/reference/odometry',
                                      reference_odometry_spec(shifted, datum),
                                      shifted.stamp_ns))
    records += bags.sample_records(make_samples())
    bags.write_records(tmp_path / 'b', sorted(records, key=lambda r: r.log_time_ns))
    reference = bags.read_bag(tmp_path / 'b').reference
    merged = [math.isfinite(r.azimuth_rad) for r in reference]
    assert merged == [True, True, True, False, False]


def test_writers_refuse_existing_paths(tmp_path):
    (tmp_path / 'b').mkdir()
    with pytest.raises(bags.BagError, match='exists already'):
        bags.write_samples_bag(tmp_path / 'b', make_samples())
    with pytest.raises(bags.BagError, match='exists already'):
        bags.write_solutions(tmp_path / 'b', [], LocalTangentPlane(LAT0, LON0))
    with pytest.raises(bags.BagError, match='must end in .bag'):
        bags.write_samples_bag(tmp_path / 'c', make_samples(), storage=bags.BagFormat.ROS1)


def test_one_type_per_topic(tmp_path):
    records = [bags.BagRecord('/x', gyro_spec(GyroSample(ns(0), 0.0)), ns(0)),
               bags.BagRecord('/x', speed_spec(SpeedSample(ns(1), 0.0)), ns(1))]
    with pytest.raises(bags.BagError, match='one type per topic'):
        bags.write_records(tmp_path / 'b', records)


def solutions(n: int = 20):
    out = []
    for k in range(n):
        azimuth = math.radians(17.0 * k % 360.0)
        out.append(NavSolution(
            stamp_ns=ns(0.1 * k), lat_rad=LAT0 + 1e-6 * k, lon_rad=LON0 + 2e-6 * k, alt_m=75.0,
            v_east_mps=5.0 * math.sin(azimuth), v_north_mps=5.0 * math.cos(azimuth),
            azimuth_rad=azimuth, yaw_rate_radps=0.01 * k, std_east_m=1.0 + k,
            std_north_m=2.0 + k, std_velocity_mps=0.1, std_azimuth_rad=0.02,
            mode=NavMode.GNSS if k < 10 else NavMode.OUTAGE))
    return out


def test_solutions_round_trip(tmp_path):
    sols = solutions()
    datum = LocalTangentPlane(LAT0, LON0, 75.0)
    summary = bags.write_solutions(tmp_path / 'out', sols, datum)
    assert summary == bags.SolutionWriteSummary(solutions_written=20, skipped_invalid=0)
    fixes = [navsatfix_to_reference(m) for _, _, _, m in bags.iter_messages(
        tmp_path / 'out', ['/riss_kfpci/fix'])]
    headings = [odometry_to_heading(m) for _, _, _, m in bags.iter_messages(
        tmp_path / 'out', ['/riss_kfpci/odometry'])]
    assert [f.stamp_ns for f in fixes] == [h.stamp_ns for h in headings] == [
        s.stamp_ns for s in sols]
    assert [f.lat_rad for f in fixes] == pytest.approx([s.lat_rad for s in sols], abs=1e-15)
    assert [f.lon_rad for f in fixes] == pytest.approx([s.lon_rad for s in sols], abs=1e-15)
    azimuth_error = np.remainder(np.array([h.azimuth_rad for h in headings])
                                 - [s.azimuth_rad for s in sols] + math.pi, 2 * math.pi) - math.pi
    assert np.max(np.abs(azimuth_error)) < 1e-12
    types = {topic: msgtype for topic, msgtype, _, _ in bags.iter_messages(tmp_path / 'out')}
    assert types == {'/riss_kfpci/fix': NAV_SAT_FIX, '/riss_kfpci/odometry': ODOMETRY}
    last = [m for t, _, log_ns, m in bags.iter_messages(tmp_path / 'out', ['/riss_kfpci/odometry'])
            if log_ns == sols[-1].stamp_ns][0]
    assert last.pose.covariance[0] == pytest.approx(20.0 ** 2)
    assert last.pose.covariance[7] == pytest.approx(21.0 ** 2)
    assert last.twist.twist.linear.x == pytest.approx(5.0)


def test_non_finite_solutions_are_not_written(tmp_path, caplog):
    sols = solutions(5)
    bad = sols[2]._replace(std_azimuth_rad=math.inf)
    summary = bags.write_solutions(tmp_path / 'out', sols[:2] + [bad] + sols[3:],
                                   LocalTangentPlane(LAT0, LON0))
    assert summary == bags.SolutionWriteSummary(4, 1)
    assert 'std_azimuth_rad' in caplog.text
    stamps = [log_ns for _, _, log_ns, _ in bags.iter_messages(tmp_path / 'out',
                                                               ['/riss_kfpci/fix'])]
    assert sols[2].stamp_ns not in stamps and len(stamps) == 4
