"""The tolerant comparisons of committed figures (test/tolerance.py) catch what matters."""
from tolerance import close, differences, text_close


def test_the_last_digit_of_another_cpu_is_equal_a_real_change_is_not():
    assert close({"a": [0.002614110296695127]}, {"a": [0.0026141102966951275]})
    assert not close({"a": [0.0026141]}, {"a": [0.0026142]})
    assert not close({"a": 1.0}, {"a": 1.0, "b": 2.0})
    assert not close([1.0, 2.0], [1.0])
    assert not close("flu", "frd") and close("flu", "flu")
    assert not close(True, 1)
    assert differences({"x": {"y": 1.0}}, {"x": {"y": 2.0}}) == [".x.y: 1.0 != 2.0"]


def test_texts_are_equal_but_for_the_last_digits():
    assert text_close("a: [0.002614110296695127, 3]\n", "a: [0.0026141102966951275, 3]\n")
    assert not text_close("a: [0.0026, 3]\n", "a: [0.0027, 3]\n")
    assert not text_close("a: 1\n", "b: 1\n")
    assert not text_close("a: 1 2\n", "a: 1\n")
