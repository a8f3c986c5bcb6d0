import _signal  # first of all: Ctrl-C and SIGTERM wait (held back, not lost) until the program answers them

_signal.pthread_sigmask(_signal.SIG_BLOCK, (_signal.SIGINT, _signal.SIGTERM))

from cli.startup import guard_startup  # noqa: E402

guard_startup()  # in the `intersect` program, a signal from here on is one line and exit 130
