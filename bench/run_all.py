"""Run every benchmark and print the figures side by side with their baselines."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import (  # noqa: E402
    adc,
    camera_movers,
    camera_render,
    can,
    cpu,
    decoder,
    flow,
    latency,
    processing,
    record,
    replay,
    robot,
    sick,
    stereo,
    timing_figures,
    video,
    vision,
    worker_cost,
)


def main() -> None:
    for name, module in (("decoder throughput", decoder), ("end-to-end latency", latency),
                         ("daemon CPU", cpu), ("SICK LMS2xx", sick),
                         ("ADC and PSD", adc), ("CAN encoders", can), ("frame grabber", video),
                         ("processing", processing), ("camera model, intruder, landmarks",
                                                      vision),
                         ("stereo", stereo), ("optic flow", flow),
                         ("camera twin painting movers", camera_movers),
                         ("camera twin rendering", camera_render),
                         ("timing figures the tests no longer assert", timing_figures),
                         ("percept record", record),
                         ("replay against the live run", replay),
                         ("a worker's cost per message", worker_cost),
                         ("the whole robot", robot)):
        print(f"== {name} ==", flush=True)
        module.main()
        print(flush=True)


if __name__ == "__main__":
    main()
