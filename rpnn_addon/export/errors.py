"""The one error the export raises."""


class ExportError(Exception):
    """The scene cannot be exported; the message says why and what to do."""
