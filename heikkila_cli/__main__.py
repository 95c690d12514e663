import os
import signal


def _early_exit(signum, frame):  # until main() installs the real handler: nothing to clean up yet
    os.write(2, b"heikkila: interrupted\n" if signum == signal.SIGINT else b"heikkila: terminated\n")
    os._exit(130 if signum == signal.SIGINT else 143)


if __name__ == "__main__":  # pragma: no cover
    signal.signal(signal.SIGINT, _early_exit)
    signal.signal(signal.SIGTERM, _early_exit)

from heikkila_cli.cli.main import main  # noqa: E402

if __name__ == "__main__":  # pragma: no cover
    main()
