"""``quanser.common`` of the double: the SDK's base error (``error_code``, ``get_error_message``)."""

from __future__ import annotations


class GenericError(Exception):
    """A Quanser error: ``error_code`` is the SDK's negative error number.

    As in the SDK, ``__init__`` keeps only the code (``str(error)`` says little); the text comes from
    :meth:`get_error_message`.
    """

    MESSAGES: dict[int, str] = {}
    """Texts of the codes the double raises (subclasses add theirs)."""

    def __init__(self, error_code: int):
        self.error_code = error_code

    def get_error_message(self, locale: str | None = None, buffer_size: int = -1) -> str:
        del locale, buffer_size  # the double has one language and no buffer to size
        return self.MESSAGES.get(self.error_code, f"Quanser error {self.error_code}")
