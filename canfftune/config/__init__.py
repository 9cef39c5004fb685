"""What the files say: profiles, their ``[csp]`` table and machine files, read by one TOML
table reader into frozen dataclasses (SI units; drive units only in ``[scaling]``)."""
