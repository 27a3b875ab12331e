"""``telemicro-runtime watch``: live plots and a status line of a running loop's telemetry.

::

    telemicro-runtime watch [--port P] [--host 127.0.0.1] [--signals a,b,...] [--window S]
                            [--interval-ms MS] [--frames N --out FIG.png] [--json]

Interactive (a display is available): one matplotlib figure with one axis per signal, redrawn
every ``--interval-ms``, and the status line (cycle rate, latency, flywheel speeds, safe state)
rewritten in the terminal.  Headless (``--frames N``, for tests and logging): N frames of
``--interval-ms`` each are received and drawn off-screen (Agg), the status line is printed once
per frame, and the last frame is saved to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Sequence

from .rigconfig import port_number
from .telemetry import TelemetryError, TelemetryReceiver

__all__ = ["Watch", "main"]


class Watch:
    """The figure of ``watch``: one axis per shown signal, updated from a receiver.

    Parameters
    ----------
    receiver : TelemetryReceiver
    signals : sequence of str, optional
        Signals to plot (default: every signal of the schema except the flywheels, which the
        status line shows, up to 8).
    """

    def __init__(self, receiver: TelemetryReceiver, signals: Sequence[str] | None = None):
        import matplotlib.pyplot as plt

        self.rx = receiver
        self.wanted = list(signals) if signals else None
        self.plt = plt
        self.fig = plt.figure(figsize=(9, 7))
        self.axes: dict = {}
        self.lines: dict = {}
        self._names: list[str] = []
        self.title = self.fig.suptitle("telemicro watch: waiting for telemetry")

    def _layout(self) -> None:
        names = self.wanted or [n for n in self.rx.names if not n.startswith("state_xf_")][:8]
        names = [n for n in names if n in self.rx.series]
        if names == self._names:
            return
        self.fig.clf()
        self.title = self.fig.suptitle("")
        self.axes, self.lines = {}, {}
        for i, n in enumerate(names):
            ax = self.fig.add_subplot(len(names), 1, i + 1)
            (self.lines[n],) = ax.plot([], [], lw=1)
            ax.set_ylabel(n, fontsize=8)
            ax.tick_params(labelsize=7)
            self.axes[n] = ax
        if names:
            self.axes[names[-1]].set_xlabel("loop time [s]")
        self._names = names

    def update(self) -> None:
        """Redraw with what the receiver holds."""
        self._layout()
        t = list(self.rx.time)
        for n, line in self.lines.items():
            line.set_data(t, list(self.rx.series[n]))
            ax = self.axes[n]
            ax.relim()
            ax.autoscale_view()
        s = self.rx.status()
        state = "SAFE STATE" if s["safe"] else "running"
        self.title.set_text(f"telemicro watch: cycle {s['cycle']}, {s['cycle_rate_hz'] / 1e3:.2f} kHz, {state}")
        self.fig.canvas.draw_idle()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``telemicro-runtime watch`` (exit 0; 2 on bad input).

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments.
    """
    ap = argparse.ArgumentParser(prog="telemicro-runtime watch", description="Live plots of a running loop.")
    ap.add_argument("--port", type=port_number, default=47001, help="telemetry port (the design's [runtime] telemetry_port)")
    ap.add_argument("--host", default="127.0.0.1", help="local address to listen on (default loopback)")
    ap.add_argument("--signals", help="comma-separated signals to plot (default: all but the flywheels)")
    ap.add_argument("--window", type=float, default=5.0, help="seconds of history (default 5)")
    ap.add_argument("--interval-ms", type=int, default=100, help="redraw interval (default 100 ms)")
    ap.add_argument("--frames", type=int, help="headless: draw this many frames, then save --out and exit")
    ap.add_argument("--out", help="figure file written after the last frame (headless)")
    ap.add_argument("--json", action="store_true", help="headless: print the final status as JSON")
    ns = ap.parse_args(argv)
    if ns.frames is not None and (ns.frames < 1 or not ns.out):
        print("telemicro-runtime watch: --frames N needs N >= 1 and --out FIG.png", file=sys.stderr)
        return 2
    headless = ns.frames is not None
    if headless:
        import matplotlib

        matplotlib.use("Agg")
    try:
        rx = TelemetryReceiver(ns.port, ns.host, ns.window)
    except TelemetryError as exc:
        print(f"telemicro-runtime watch: {exc}", file=sys.stderr)
        return 2
    with rx:
        w = Watch(rx, ns.signals.split(",") if ns.signals else None)
        dt = ns.interval_ms / 1000.0
        if headless:
            for _ in range(ns.frames):
                rx.poll(dt)
                w.update()
                if not ns.json:
                    print(rx.status_line(), flush=True)
            Path(ns.out).parent.mkdir(parents=True, exist_ok=True)
            w.fig.savefig(ns.out, dpi=80)
            if ns.json:
                s = rx.status()
                print(json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in s.items()}))
            return 0
        w.plt.ion()
        w.plt.show()
        try:
            while w.plt.fignum_exists(w.fig.number):
                rx.poll(0.0)
                w.update()
                sys.stdout.write("\r" + rx.status_line()[:200].ljust(200))
                sys.stdout.flush()
                w.plt.pause(dt)
        except KeyboardInterrupt:
            pass
        print()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
