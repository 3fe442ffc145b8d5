"""The command line's entry point (the ``wfjax`` script and ``python -m wfjax``).

Ctrl-C (SIGINT) and SIGTERM are held from this module's first lines, before the command's
own modules load (about 0.1 s of imports), and handed to the command's handling
(``wfjax.cli``), which answers them in one line with nothing written. Only the interpreter's
own start, before any of wfjax runs, is outside it: a signal there ends the process as the
signal's default does (no output, nothing written). Nothing else imports this module.
"""

import signal

_HELD: list[int] = []  # the signals that arrived before the command's handlers went in


def _hold(signum, frame) -> None:
    _HELD.append(signum)


for _name in ("SIGINT", "SIGTERM"):
    signal.signal(getattr(signal, _name), _hold)


def main() -> int:
    from wfjax import cli

    return cli.main(held=_HELD)


if __name__ == "__main__":
    raise SystemExit(main())
