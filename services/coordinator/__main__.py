"""Cycle coordinator service."""
from .service import main

main()
