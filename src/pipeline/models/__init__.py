"""Models of the shape transition: deviation models (CSDM and its stand-ins) and the CSAM."""
