"""CANopen (CiA 301) subset: frame codecs, object dictionary, SDO server, PDOs, master."""
