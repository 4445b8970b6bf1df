"""Shared service runtime: every process of the stack runs inside a `Service`."""
from .config import ConfigError
from .service import MalformedMessage, Publisher, Service

__all__ = ["ConfigError", "MalformedMessage", "Publisher", "Service"]
