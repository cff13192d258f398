"""The add-on's error text for a failed backend run: the backend's first error and
its fix, never a traceback."""

from rpnn_addon.backend import error_message


def test_addon_shows_the_first_error_and_its_fix_not_a_traceback():
    assert error_message(["rpnn: fallback: 3%", "rpnn: error: -o 'x' is a folder", "  fix: give a file path",
                          "rpnn: error: later"], 2) == "-o 'x' is a folder\n  fix: give a file path"
    crash = ["Traceback (most recent call last):", '  File "cli.py", line 3, in main',
             "IsADirectoryError: [Errno 21] Is a directory: 'x'"]
    message = error_message(crash, 1)
    assert "IsADirectoryError" in message and "Traceback" not in message and "File " not in message
    assert error_message(["Segmentation fault"], -9) == "the backend was killed by signal 9: Segmentation fault"
