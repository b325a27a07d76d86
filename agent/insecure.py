"""Secure unless told otherwise (issue #24): a process that opens a fleet session needs
credentials (`--pki DIR`, or the three `--tls-*` files) or an explicit `--insecure`.

Every such command (`uav-agent`, `uav-router`, `uav-ctl`, the harness's field, ground station
and observer) asks `decide` once its flags are checked: no credentials and no `--insecure` is
one line and exit 2 saying how to make them; both is one line too. `--insecure` runs plain
`tcp/` as before the default changed, with the WARNING of `warning` at start.
"""

from __future__ import annotations

# how a fleet's credentials are made: the same command in every tool's error line
MAKE_PKI = "uav-pki DIR --uavs uav-{0..3} --operator --observer --field --ground"
# what --insecure costs, said in the error line and in the warning
MESH_RISK = "any peer on the network then joins and steers the fleet"
FIELD_RISK = ("any peer on the field network then answers for sensors and has their "
              "readings deleted")
GROUND_RISK = "any peer on the field network then has made-up readings stored as the fleet's"
TOOL_RISK = "commands and statuses then travel unauthenticated, to a fleet that runs --insecure"


def no_credentials(risk: str = MESH_RISK) -> str:
    """The one line (after the program's prefix) of a start without credentials."""
    return (f"no credentials: make a fleet's with '{MAKE_PKI}' and give --pki DIR, "
            f"or run with --insecure ({risk})")


def decide(credentials: bool, insecure: bool, risk: str = MESH_RISK,
           flags: str = "--pki") -> None:
    """ValueError unless exactly one of credentials (named by `flags`) and --insecure was
    given."""
    if credentials and insecure:
        raise ValueError(f"--insecure with {flags}: give credentials or --insecure, not both")
    if not credentials and not insecure:
        raise ValueError(no_credentials(risk))


def warning(risk: str = MESH_RISK) -> str:
    """The WARNING an --insecure process logs at start."""
    return f"--insecure: no TLS, no ACL, plain tcp/ ({risk})"
