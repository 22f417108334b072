"""troca-drake: the TROCA fleet of MECA-controlled transport robots in one Drake diagram."""

__version__ = "0.1.0"
