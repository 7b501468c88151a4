"""Shared pytest plugins: the Playwright/chromium fixtures of ``tests/browser.py``."""

pytest_plugins = ["browser"]
