"""``demo`` (``make demo``): the Turin dataset as a bag replayed through the graph.

The Turin dataset converted to a bag (unless the bag is there and was made from the same
data), then replayed through the live graph with the paper's outages and evaluated.
"""
import json
import sys
from pathlib import Path

from ..data.bag_read import read_custom_data
from .convert import convert_turin
from .replay import ReplayOptions, replay_bag


def demo_bag_matches(custom, seed, duration):
    """Whether a bag's custom data say that ``convert`` made it with these settings.

    The settings are ``seed`` and ``duration``.
    """
    span = json.loads(custom.get("ins_gnss_fusion.span") or "{}")
    return (str(custom.get("ins_gnss_fusion.seed", "")) == str(seed)
            and span.get("duration_limit_s") == (None if duration is None else float(duration)))


def ensure_bag(dataset, bag, seed=0, duration=None, reconvert=False,
               log=lambda m: print(m, file=sys.stderr)):
    """The converted Turin bag at ``bag``, made unless it is there from the same data.

    Made (again) unless it is there with the same seed and duration (``reconvert``: always
    made).
    """
    bag = Path(bag)
    fresh = True
    if bag.is_dir() and any(bag.iterdir()) and not reconvert:
        try:
            fresh = not demo_bag_matches(read_custom_data(bag), seed, duration)
        except Exception:   # noqa: BLE001 - an unreadable bag is simply made again
            fresh = True
    if fresh:
        log(f"== convert {dataset} -> {bag}")
        return convert_turin(dataset, bag, seed=seed, duration=duration, force=True)
    log(f"== reusing {bag} (seed {seed}; --reconvert to make it again)")
    return None


def run_demo(replay: ReplayOptions, seed=0, duration=None, reconvert=False,
             log=lambda m: print(m, file=sys.stderr)):
    """Convert (:func:`ensure_bag`), then replay (:func:`~.replay.replay_bag`).

    Returns ``(the BagWriteResult or None when reused, the ReplayOutcome)``.
    """
    written = ensure_bag(replay.dataset, replay.bag, seed, duration, reconvert, log)
    log(f"== replay {replay.bag} with {replay.outages} -> {replay.out}")
    return written, replay_bag(replay, log, command="ins-gnss-fusion demo")
