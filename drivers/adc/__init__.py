"""Analog-to-digital converters: one interface (:mod:`drivers.adc.base`), several backends.

* :mod:`drivers.adc.iio`      Linux IIO (sysfs one-shot reads and buffered capture)
* :mod:`drivers.adc.ads1115`  TI ADS1115 register by register over I2C (smbus2-style bus)
* :mod:`drivers.adc.mcp3008`  Microchip MCP3008 over SPI (spidev-style device)
"""
