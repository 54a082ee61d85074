"""The FMU layer: reading model descriptions, the checked FMI call path, building our FMUs.

- :mod:`.slave`: :class:`FmuUnit` (an FMU file read and extracted once), :class:`Slave` (one
  instance, every call checked), :class:`InstancePool`;
- :mod:`.build` and :mod:`.native`: ``orchestrate build`` (pythonfmu plus the native loader);
- :mod:`.crosscheck`: FMI cross-check files; :mod:`.port_docs`: the port tables of the docs.
"""
