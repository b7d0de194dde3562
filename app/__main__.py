"""`python -m app` runs the roadgrade command line."""

from app.entry import main

main()
