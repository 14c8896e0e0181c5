"""The command line's grammar: argument types with bounds, the shared options, the parser.

Every number from the command line is checked here (finite, inside its bounds, each named in its
``--help``); a misspelt option is named with its nearest spelling before anything else is
checked; ``--help`` shows each default once.
"""

from __future__ import annotations

import argparse
import difflib
import math

#: Bounds on numbers from the command line (each one also named in its --help).
MAX_HOLD_S = 60.0
MAX_SEED = 2**31 - 1
MAX_UPDATES = 100_000
MAX_TRIALS = 1_000
MAX_BENCH_ROLLOUTS = 1_000_000
MAX_NAIVE_ROLLOUTS = 1_000


# -- argument types ---------------------------------------------------------------------------
def finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def bounded_float(lo: float, hi: float, *, lo_open: bool = False):
    def parse(text: str) -> float:
        value = finite(text)
        if value < lo or (lo_open and value == lo) or value > hi:
            raise argparse.ArgumentTypeError(
                f"must lie in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {text}")
        return value
    return parse


def bounded_int(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must lie in [{lo}, {hi}], got {value}")
        return value
    return parse


def workers_type(text: str) -> int:
    from ..sim.parallel import max_workers
    return bounded_int(1, max_workers())(text)


# -- the parser ---------------------------------------------------------------------------------
class HelpFormatter(argparse.HelpFormatter):
    """Each option's default once: appended where the help does not already say it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or \
                action.option_strings == [] or isinstance(action, argparse._HelpAction):
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser that names a misspelt option first ("--lod: unknown option, did you
    mean --load?") and checks its commands' required options after that."""

    def parse_args(self, args=None, namespace=None):
        ns, extras = self.parse_known_args(args, namespace)
        sub = getattr(ns, "_parser", self)
        if extras:
            known = [s for a in sub._actions for s in a.option_strings]
            unknown = next((e for e in extras if e.startswith("-")), extras[0])
            guess = difflib.get_close_matches(unknown.split("=")[0], known, n=1)
            hint = f", did you mean {guess[0]}?" if guess else ""
            sub.error(f"{unknown}: unknown option{hint}" if unknown.startswith("-")
                      else f"unexpected argument {unknown!r}")
        missing = [flag for flag, dest in getattr(ns, "_required", ())
                   if getattr(ns, dest) is None]
        if missing:
            sub.error(f"the following arguments are required: {', '.join(missing)}")
        return ns


def command(sub, name: str, help_text: str, *, required=()):
    """A sub-command whose ``required`` (flag, dest) options are checked after parsing."""
    p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
    p.set_defaults(_parser=p, _required=tuple(required))
    return p


# -- shared options -------------------------------------------------------------------------------
def add_model(p) -> None:
    from ..arm.loading import BUILTIN_MODELS, DEFAULT_MODEL
    p.add_argument("--model", default=DEFAULT_MODEL, metavar="NAME_OR_YAML",
                   help=f"arm: a built-in name ({', '.join(BUILTIN_MODELS)}) or a scenario file "
                        "(.yaml: a model file and its series springs, see models/README.md)")


def add_workers(p) -> None:
    from ..sim.parallel import available_cores, max_workers
    p.add_argument("--workers", type=workers_type, default=None, metavar="N",
                   help=f"worker processes, 1..{max_workers()} (default: the cores here, "
                        f"{available_cores()})")


def add_weights(p) -> None:
    p.add_argument("--weights", metavar="PATH",
                   help="weights .npz (its .json beside it) trained for --model (default: the "
                        "model's shipped weights)")


def add_scheduler(p) -> None:
    from ..sim.cluster import TIMEOUT_S
    g = p.add_argument_group("Dask cluster (needs the [dask] extra; docs/reliability.md)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the rollouts on Dask: 'local:N' (N single-threaded worker processes "
                        "here, on 127.0.0.1 with temporary TLS credentials), 'tls://HOST:PORT' "
                        "(a running scheduler, mutual TLS: see --tls-*) or 'tcp://HOST:PORT' "
                        "(unencrypted: loopback only, unless --insecure-scheduler)")
    for flag, what, key in (
            ("--tls-ca-file", "the CA that signed the cluster's certificates", "ca-file"),
            ("--tls-cert", "this client's certificate", "client.cert"),
            ("--tls-key", "this client's private key (if not in --tls-cert)", "client.key")):
        g.add_argument(flag, metavar="PEM", default=argparse.SUPPRESS,
                       help=f"with a tls:// scheduler: {what} (default: Dask's config "
                            f"distributed.comm.tls.{key})")
    g.add_argument("--insecure-scheduler", action="store_true",
                   help="accept a plain tcp:// scheduler on another host: INSECURE, anyone who "
                        "can reach it runs code on its workers")
    g.add_argument("--scheduler-timeout", type=bounded_float(1.0, 3600.0), default=TIMEOUT_S,
                   metavar="S", help="seconds to connect; a scheduler that stops answering or "
                                     "has no workers this long ends the run (a closed "
                                     "connection ends it at once)")


def add_plant_scales(p) -> None:
    for what, name in (("k", "spring stiffness"), ("c", "damping")):
        p.add_argument(f"--plant-{what}-scale", type=bounded_float(0.5, 2.0), nargs="+",
                       default=None, metavar="S",
                       help=f"the plant's {name} is S x the model's (one number, or one per "
                            "joint; 0.5..2): the controller keeps its model")


def add_online(p) -> None:
    p.add_argument("--unknown-load", action="store_true",
                   help="hide the load from the controller: f2 is mixed inside the Diagram for "
                        "the load estimated from the springs (the plant carries the true one)")
    p.add_argument("--adapt", action="store_true",
                   help="self-calibration: identify the load, springs and dampers online and "
                        "plan the last quarter of each movement with them (for a plant that is "
                        "not the model: --plant-k-scale, --plant-c-scale)")
    add_encoders(p)


def add_encoders(p, needs: str = "--unknown-load, --adapt or --switch-goal") -> None:
    """The joint encoders the online controller reads (docs/sensors.md)."""
    from ..online.options import MAX_ENCODER_BITS, MIN_ENCODER_BITS
    p.add_argument("--encoder-bits", type=bounded_int(MIN_ENCODER_BITS, MAX_ENCODER_BITS),
                   default=None, metavar="B",
                   help="read every joint through absolute encoders of B bits per turn on both "
                        f"sides of its spring ({MIN_ENCODER_BITS}..{MAX_ENCODER_BITS}; 14 bits "
                        "resolve 3.8e-4 rad), velocities differentiated from the readings "
                        f"(with {needs}; default: the plant's exact state)")
    p.add_argument("--encoder-noise", type=bounded_float(0.0, 0.1), default=0.0, metavar="RAD",
                   help="std of the white Gaussian noise of each drive-side encoder reading "
                        f"(0..0.1 rad, every 40 ms; combines with --encoder-bits; with {needs})")


def add_json(p, what: str = "print one strict JSON object instead of the text") -> None:
    p.add_argument("--json", action="store_true", help=what)
