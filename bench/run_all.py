"""Run every benchmark and print the figures side by side with their baselines."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import adc, can, cpu, decoder, latency, processing, sick, video  # noqa: E402


def main() -> None:
    for name, module in (("decoder throughput", decoder), ("end-to-end latency", latency),
                         ("daemon CPU", cpu), ("SICK LMS2xx", sick),
                         ("ADC and PSD", adc), ("CAN encoders", can), ("frame grabber", video),
                         ("processing", processing)):
        print(f"== {name} ==", flush=True)
        module.main()
        print(flush=True)


if __name__ == "__main__":
    main()
