"""etouch-tools: emotion-aware touch sessions from robot e-skin, as MCAP files."""

__version__ = "0.1.0"
