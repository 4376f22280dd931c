"""The lab's one-off investigations, one folder per experiment; run each from the repository root as
``python -m studies.<experiment>.<script>`` (they use only the library's public API)."""
