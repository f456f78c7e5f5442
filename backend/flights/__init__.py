"""Flights: the recorder of live sessions (:mod:`backend.flights.recorder`)."""
