import sys

try:
    from .cli import main
except KeyboardInterrupt:  # Ctrl-C while Python is still importing the command line itself
    sys.stderr.write("s2p2-edge: interrupted\n")
    sys.exit(130)

sys.exit(main())
