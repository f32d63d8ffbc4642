"""Test doubles for the drivers: scripted and responsive transports, a fake nidaqmx Task API."""
