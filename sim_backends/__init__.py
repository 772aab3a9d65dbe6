"""Simulated devices and world: implement the :mod:`drivers` interfaces and emulate the vendors'
wire protocols, so the real drivers are exercised byte for byte."""
