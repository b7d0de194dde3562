"""`python -m app` runs the roadgrade command line."""

from app.cli import main

main()
