"""The ``ptv`` command.

Exit codes: 0 success; 2 bad input or usage (one line on stderr, no traceback);
1 an internal error (one line, or the traceback with ``--debug``).
Subcommands live beside the code they drive and register themselves here.
"""

import argparse
import importlib
import json
import sys
import warnings

from ptv.errors import InputError

__all__ = ["main", "build_parser"]

# modules providing register(subparsers); each adds one subcommand
SUBCOMMANDS = [
    "ptv._cli_info",
    "ptv._cli_analyze",
    "ptv._cli_batch",
    "ptv.synth._cli",
    "ptv.bim._cli",
    "ptv._cli_compare",
]
# the subcommand each registers: a command line naming one builds only its parser (the
# others' imports are not paid: ``ptv analyze`` imported ptv.bim, and with it numba,
# 0.4-0.6 s of every run, for the ``simulate`` subcommand's options)
_COMMAND_OF = {"ptv._cli_info": "info", "ptv._cli_analyze": "analyze", "ptv._cli_batch": "batch",
               "ptv.synth._cli": "synth", "ptv.bim._cli": "simulate", "ptv._cli_compare": "compare"}
# options before the subcommand that take no value
_GLOBAL_FLAGS = ("-q", "--quiet", "--debug")


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2."""

    def error(self, message):
        raise _UsageError(f"{message} (see '{self.prog} --help')")


def add_acquisition_options(parser):
    """Options every video-reading subcommand shares (acquisition overrides)."""
    parser.add_argument("--fps", type=float, default=None, metavar="F",
                        help="acquisition frame rate in frames/s (default: the sidecar's, else the container's "
                             "rate with a warning: it may be a playback rate)")
    parser.add_argument("--um-per-px", type=float, default=None, dest="um_per_px", metavar="S",
                        help="pixel size in the object plane in um/px (default: the sidecar's; required)")
    parser.add_argument("--channel", type=int, choices=(0, 1, 2), default=None,
                        help="colour files: use the red (0), green (1) or blue (2) channel "
                             "(default: luminance)")


def _named_command(argv):
    """The subcommand ``argv`` names (its first word after the global flags), or None."""
    for word in argv:
        if word in _GLOBAL_FLAGS:
            continue
        return word if word in _COMMAND_OF.values() else None
    return None


def build_parser(command=None):
    """The parser of every subcommand, or (``command``) of that one only."""
    parser = _Parser(prog="ptv", description="Particle tracking velocimetry around red blood cells in capillaries.")
    parser.add_argument("--version", action="version", version=f"ptv {_version()}")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--debug", action="store_true", help="show the traceback of internal errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in SUBCOMMANDS:
        if command is None or _COMMAND_OF[name] == command:
            importlib.import_module(name).register(sub)
    for subparser in sub.choices.values():
        _add_global_options(subparser)
    return parser


def _add_global_options(parser):
    """-q/--quiet and --debug where users type them, after the subcommand too.

    SUPPRESS as default: the subcommand's parser adds the attribute only when the option
    is given, so it does not reset one given before the subcommand.
    """
    options = parser.add_argument_group("general options")
    options.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                         help="no progress bars (also: PTV_QUIET=1)")
    options.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                         help="show the traceback of internal errors")


def _version():
    from ptv import __version__

    return __version__


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"ptv: warning: {message}", file=sys.stderr)


def main(argv=None):
    """Run the command line; return the exit code (also used by the console script)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv
    try:
        parser = build_parser(_named_command(argv))
        args = parser.parse_args(argv)
        if args.quiet:
            from ptv._progress import set_quiet

            set_quiet(True)
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = _show_warning
            code = args.func(args)
        return 0 if code is None else int(code)
    except _UsageError as exc:
        print(f"ptv: error: {exc}", file=sys.stderr)
        return 2
    except InputError as exc:
        print(f"ptv: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # unreadable input, unwritable output: the user's environment
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"ptv: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ptv: interrupted", file=sys.stderr)
        return 130
    except SystemExit as exc:  # --help and --version exit 0 through argparse
        return exc.code if isinstance(exc.code, int) else 0
    except Exception as exc:
        if debug:
            raise
        print(f"ptv: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1


def print_json(obj):
    json.dump(obj, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def _entry():  # pragma: no cover
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    _entry()
