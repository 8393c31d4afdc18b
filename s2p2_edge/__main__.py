import sys

try:
    from .cli import main
except KeyboardInterrupt:  # Ctrl-C while Python is still importing the command line itself
    # (the command's name from the command line as typed: the list of commands is not imported yet)
    words = [a for a in sys.argv[1:] if not a.startswith("-")]
    name = f"s2p2-edge {words[0]}" if words and words[0].replace("-", "").isalpha() else "s2p2-edge"
    sys.stderr.write(f"{name}: interrupted\n")
    sys.exit(130)

sys.exit(main())
