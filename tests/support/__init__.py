"""Helpers shared by the test modules (no tests here): named so that pytest does not collect them."""
