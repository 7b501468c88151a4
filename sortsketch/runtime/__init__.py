"""The robot runtime: ``run(main, drivers)``, the pure ``main``, tick sampling (the session
loop that runs on it is :mod:`sortsketch.session`)."""

from sortsketch.runtime.main import TickOutput, make_main
from sortsketch.runtime.run import make_time_driver, run
from sortsketch.runtime.ticks import Tick, sample_ticks

__all__ = ["Tick", "TickOutput", "make_main", "make_time_driver", "run", "sample_ticks"]
