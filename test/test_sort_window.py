"""The sort window's release order: stamp order, measurements first at equal stamps, and
items on the GNSS clock released at their stamp less the IMU clock's offset as it is
estimated when each is next in line (``core.input_order.SortWindow``)."""
import math
from dataclasses import dataclass

from ins_gnss_fusion.core.input_order import IMU, MEASUREMENT, SortWindow


@dataclass
class Fix:
    t: float
    order: int = 0
    name: str = "fix"


def _window(offset=None, window=10.0):
    out = []
    win = SortWindow(window, lambda prio, item: out.append(item), offset)
    return win, out


def _names(out):
    return [x.name if isinstance(x, Fix) else x for x in out]


def test_without_an_offset_the_clocked_items_keep_the_one_stamp_order():
    win, out = _window(lambda: 0.0)
    for t in (0.0, 0.25, 0.5, 0.75):
        win.push(t, IMU, t)
    win.push(0.5, MEASUREMENT, Fix(0.5, 1, "vel"), on_clock=True)
    win.push(0.5, MEASUREMENT, Fix(0.5, 0, "pos"), on_clock=True)
    win.push(0.25, MEASUREMENT, Fix(0.25, 2, "wheel"))
    assert len(win) == 7
    win.drain(math.inf)
    assert _names(out) == [0.0, "wheel", 0.25, "pos", "vel", 0.5, 0.75]
    assert len(win) == 0


def test_a_clocked_item_goes_before_the_imu_samples_after_it_on_the_filter_time():
    win, out = _window(lambda: 0.5)
    win.push(2.0, MEASUREMENT, Fix(2.0), on_clock=True)
    for k in range(12):
        win.push(0.25 * k, IMU, 0.25 * k)
    win.drain(math.inf)
    # stamped 2.0 on the GNSS clock, 1.5 on the IMU's: before the sample at 1.5 (at equal
    # stamps a measurement goes first)
    assert _names(out) == [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, "fix", 1.5, 1.75, 2.0, 2.25,
                           2.5, 2.75]


def test_the_offset_is_read_when_the_item_is_next_in_line():
    offset = [0.0]
    win, out = _window(lambda: offset[0], window=0.3)
    win.push(1.0, MEASUREMENT, Fix(1.0, name="a"), on_clock=True)
    win.push(2.0, MEASUREMENT, Fix(2.0, name="b"), on_clock=True)
    for k in range(4):
        win.push(0.25 * k, IMU, 0.25 * k)     # releases up to 0.45 (0.75 - 0.3)
    assert _names(out) == [0.0, 0.25]
    offset[0] = 0.5                          # the filter's estimate moves on
    for k in range(4, 12):
        win.push(0.25 * k, IMU, 0.25 * k)
    assert _names(out) == [0.0, 0.25, "a", 0.5, 0.75, 1.0, 1.25, "b", 1.5, 1.75, 2.0, 2.25]
    win.clear()
    assert len(win) == 0


def test_a_window_of_zero_passes_everything_through_at_once():
    win, out = _window(lambda: 0.5, window=0.0)
    win.push(1.0, IMU, 1.0)
    win.push(0.5, MEASUREMENT, Fix(0.5), on_clock=True)
    assert _names(out) == [1.0, "fix"] and len(win) == 0


def test_an_offset_that_is_not_finite_holds_nothing_back():
    win, out = _window(lambda: math.nan)
    win.push(0.5, MEASUREMENT, Fix(0.5), on_clock=True)
    for k in range(4):
        win.push(0.25 * k, IMU, 0.25 * k)
    win.drain(math.inf)
    assert _names(out) == [0.0, 0.25, "fix", 0.5, 0.75] and len(win) == 0
