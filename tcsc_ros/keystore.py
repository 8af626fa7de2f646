"""``tcsc_keystore``: an SROS2 keystore with least-privilege permissions for the package's nodes.

``tcsc_keystore create DIR [--domain-id N] [--namespace NS]`` writes the layout SROS2 uses
(``ros2 security create_keystore`` / ``create_enclave``), with our own permissions::

    DIR/public/{ca,identity_ca,permissions_ca}.cert.pem   the CA it creates (EC P-256, self-signed)
    DIR/private/{ca,identity_ca,permissions_ca}.key.pem   its key (0600)
    DIR/enclaves/governance.{xml,p7s}
    DIR/enclaves/tcsc_wac/<node>/{cert.pem, key.pem, governance.p7s, identity_ca.cert.pem,
                                  permissions_ca.cert.pem, permissions.xml, permissions.p7s}

Governance (one domain rule): no unauthenticated participants, join access control, discovery,
liveliness and RTPS messages encrypted, every topic with read/write access control and encrypted
metadata and data. Permissions (``default DENY``): every node may publish ``rosout``,
``parameter_events``, ``/diagnostics`` and ``ros_discovery_info``, and answer its own parameter
services; besides that

* ``tcsc_simulator`` publishes ``grid/*`` and ``/clock`` and subscribes to ``tcsc/susceptance_cmd``;
* a controller (``tcsc_coordinated_controller``, ``tcsc_stc_controller``) publishes the command and
  ``grid/events`` (its intrusion alarms) and subscribes to the measurements and ``/clock``;
* ``tcsc_recorder`` only subscribes (the contract topics, ``/clock``, ``/diagnostics``);
* ``tcsc_state_estimator`` turns ``grid/pmu_frames`` (and the command) into ``est/grid/*``;
* ``tcsc_pmu_server`` only subscribes to ``grid/pmu_frames`` (what it serves over C37.118.2 is
  TCP, outside DDS), ``tcsc_pdc_client`` only publishes ``grid/pmu_frames`` (what it receives):
  the server on the PMU side, the client on the control side of the TCP link.

Documents are signed as S/MIME (PKCS#7 signed data, detached, text) by the permissions CA, with
the ``cryptography`` package, as SROS2 does. Run a node in its enclave with
``--ros-args --enclave /tcsc_wac/<node>`` and ``ROS_SECURITY_KEYSTORE=DIR ROS_SECURITY_ENABLE=true
ROS_SECURITY_STRATEGY=Enforce`` (``tcsc_scenario --keystore DIR`` does this); that needs a DDS with
the security plugins (the Fast DDS of the PyPI wheels has none: node creation then fails).

``tcsc_keystore auth-key FILE`` writes a random pre-shared key for authenticated messages
(msg_defs.auth), mode 0600.
"""
from __future__ import annotations

import argparse
import datetime
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import escape

ENCLAVE_ROOT = '/tcsc_wac'
MEASUREMENTS = ('grid/rotor_angles', 'grid/rotor_speeds', 'grid/tcsc_phasors', 'grid/armature_currents')
COMMAND = 'tcsc/susceptance_cmd'
PMU_FRAMES = 'grid/pmu_frames'
EVENTS = 'grid/events'
CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'
PARAMETER_SERVICES = ('describe_parameters', 'get_parameter_types', 'get_parameters', 'list_parameters',
                      'set_parameters', 'set_parameters_atomically', 'get_type_description')
CA_NAME = 'tcsc_wac keystore CA'
VALIDITY_DAYS = 3650


@dataclass(frozen=True)
class NodePolicy:
    """The ROS topics a node may publish and subscribe to (names relative to its namespace or absolute)."""

    name: str
    publish: tuple[str, ...]
    subscribe: tuple[str, ...]


POLICIES: dict[str, NodePolicy] = {p.name: p for p in (
    NodePolicy('tcsc_simulator', MEASUREMENTS + (PMU_FRAMES, EVENTS, CLOCK), (COMMAND,)),
    NodePolicy('tcsc_coordinated_controller', (COMMAND, EVENTS), MEASUREMENTS + (CLOCK,)),
    NodePolicy('tcsc_stc_controller', (COMMAND, EVENTS), MEASUREMENTS + (CLOCK,)),
    NodePolicy('tcsc_recorder', (), MEASUREMENTS + (PMU_FRAMES, COMMAND, EVENTS, CLOCK, DIAGNOSTICS)),
    NodePolicy('tcsc_state_estimator', ('est/grid/rotor_angles', 'est/grid/rotor_speeds', EVENTS),
               (PMU_FRAMES, COMMAND, CLOCK)),
    # the C37.118.2 ends: ROS topic -> TCP (the server), TCP -> ROS topic (the client)
    NodePolicy('tcsc_pmu_server', (), (PMU_FRAMES,)),
    NodePolicy('tcsc_pdc_client', (PMU_FRAMES,), ()),
    # the wide-area relay: plant-side measurements out to remote/, the remote command back in
    NodePolicy('tcsc_channel', tuple('remote/' + t for t in MEASUREMENTS[:3]) + (COMMAND, EVENTS),
               MEASUREMENTS[:3] + ('remote/' + COMMAND,)),
)}


class KeystoreError(RuntimeError):
    pass


# -- names -------------------------------------------------------------------------------------
def _fqn(namespace: str, name: str) -> str:
    if name.startswith('/'):
        return name
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{ns}/{name}'


def dds_topics(policy: NodePolicy, namespace: str = '/') -> tuple[list[str], list[str]]:
    """(publish, subscribe) DDS topic names of ``policy``'s node (``rt/``, ``rq/``, ``rr/`` prefixes)."""
    node_fqn = _fqn(namespace, policy.name)
    pub = [f'rt{_fqn(namespace, t)}' for t in policy.publish]
    sub = [f'rt{_fqn(namespace, t)}' for t in policy.subscribe]
    # every node: logging, parameter events, diagnostics, the node graph, its parameter services
    pub += ['rt/rosout', 'rt/parameter_events', f'rt{DIAGNOSTICS}', 'ros_discovery_info']
    sub += ['ros_discovery_info']
    pub += [f'rr{node_fqn}/{s}Reply' for s in PARAMETER_SERVICES]
    sub += [f'rq{node_fqn}/{s}Request' for s in PARAMETER_SERVICES]
    return sorted(set(pub)), sorted(set(sub))


# -- XML ---------------------------------------------------------------------------------------
def governance_xml(domain_id: int) -> str:
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains>
        <id>{int(domain_id)}</id>
      </domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>ENCRYPT</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"""


def _topics_block(tag: str, topics: Sequence[str]) -> str:
    if not topics:
        return ''
    items = '\n'.join(f'            <topic>{escape(t)}</topic>' for t in topics)
    return f"""        <{tag}>
          <topics>
{items}
          </topics>
        </{tag}>
"""


def permissions_xml(enclave: str, policy: NodePolicy, domain_id: int, namespace: str = '/',
                    not_before: datetime.datetime | None = None, days: int = VALIDITY_DAYS) -> str:
    start = (not_before or datetime.datetime.now(datetime.timezone.utc)).replace(microsecond=0, tzinfo=None)
    end = start + datetime.timedelta(days=days)
    pub, sub = dds_topics(policy, namespace)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{escape(enclave)}">
      <subject_name>CN={escape(enclave)}</subject_name>
      <validity>
        <not_before>{start.isoformat()}</not_before>
        <not_after>{end.isoformat()}</not_after>
      </validity>
      <allow_rule>
        <domains>
          <id>{int(domain_id)}</id>
        </domains>
{_topics_block('publish', pub)}{_topics_block('subscribe', sub)}      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"""


# -- keys, certificates, signatures (the cryptography package) -----------------------------------
def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec
    return ec.generate_private_key(ec.SECP256R1())  # DDS-Security 9.3.1: prime256v1


def _certificate(subject: str, key, issuer_name=None, issuer_key=None, ca: bool = False):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)])
    now = datetime.datetime.now(datetime.timezone.utc)
    builder = (x509.CertificateBuilder().subject_name(name).issuer_name(issuer_name or name)
               .public_key(key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(minutes=5))
               .not_valid_after(now + datetime.timedelta(days=VALIDITY_DAYS))
               .add_extension(x509.BasicConstraints(ca=ca, path_length=1 if ca else None), critical=ca))
    if ca:
        builder = builder.add_extension(x509.KeyUsage(
            digital_signature=True, content_commitment=False, key_encipherment=False, data_encipherment=False,
            key_agreement=False, key_cert_sign=True, crl_sign=True, encipher_only=False,
            decipher_only=False), critical=True)
    return builder.sign(issuer_key or key, hashes.SHA256())


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, 'wb') as fh:
        fh.write(data)
    os.chmod(path, 0o600)


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return cert.public_bytes(serialization.Encoding.PEM)


def smime_sign(cert, key, content: bytes) -> bytes:
    """S/MIME (multipart/signed, PKCS#7 detached signature, text/plain) of ``content``."""
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.serialization import pkcs7

    return (pkcs7.PKCS7SignatureBuilder().set_data(content).add_signer(cert, key, hashes.SHA256())
            .sign(serialization.Encoding.SMIME, [pkcs7.PKCS7Options.Text, pkcs7.PKCS7Options.DetachedSignature]))


# -- the keystore ------------------------------------------------------------------------------
def create_keystore(root: str | os.PathLike, domain_id: int = 0, namespace: str = '/',
                    nodes: Sequence[str] | None = None, force: bool = False) -> dict[str, Path]:
    """Create the keystore at ``root``; returns {node name: its enclave directory}."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    root = Path(root)
    if (root / 'enclaves').exists() and not force:
        raise KeystoreError(f'{root} already holds a keystore (use --force to replace it)')
    if force and root.exists():
        for sub in ('public', 'private', 'enclaves'):
            shutil.rmtree(root / sub, ignore_errors=True)
    names = list(nodes or POLICIES)
    unknown = [n for n in names if n not in POLICIES]
    if unknown:
        raise KeystoreError(f'no policy for {unknown}; known nodes: {sorted(POLICIES)}')
    for sub in ('public', 'private', 'enclaves'):
        (root / sub).mkdir(parents=True, exist_ok=True)
    os.chmod(root / 'private', 0o700)
    ca_key = _new_key()
    ca_cert = _certificate(CA_NAME, ca_key, ca=True)
    for which in ('ca', 'identity_ca', 'permissions_ca'):   # one CA for both roles, as SROS2 does
        (root / 'public' / f'{which}.cert.pem').write_bytes(_pem_cert(ca_cert))
        _write_private(root / 'private' / f'{which}.key.pem', _pem_key(ca_key))
    gov = governance_xml(domain_id).encode()
    (root / 'enclaves' / 'governance.xml').write_bytes(gov)
    signed_gov = smime_sign(ca_cert, ca_key, gov)
    (root / 'enclaves' / 'governance.p7s').write_bytes(signed_gov)
    out: dict[str, Path] = {}
    for name in names:
        enclave = f'{ENCLAVE_ROOT}/{name}'
        d = root / 'enclaves' / enclave.lstrip('/')
        d.mkdir(parents=True, exist_ok=True)
        key = _new_key()
        cert = _certificate(enclave, key, issuer_name=ca_cert.subject, issuer_key=ca_key)
        _write_private(d / 'key.pem', _pem_key(key))
        (d / 'cert.pem').write_bytes(_pem_cert(cert))
        (d / 'identity_ca.cert.pem').write_bytes(_pem_cert(ca_cert))
        (d / 'permissions_ca.cert.pem').write_bytes(_pem_cert(ca_cert))
        (d / 'governance.p7s').write_bytes(signed_gov)
        perm = permissions_xml(enclave, POLICIES[name], domain_id, namespace).encode()
        (d / 'permissions.xml').write_bytes(perm)
        (d / 'permissions.p7s').write_bytes(smime_sign(ca_cert, ca_key, perm))
        out[name] = d
    # sanity: what we wrote parses back
    x509.load_pem_x509_certificate((root / 'public' / 'ca.cert.pem').read_bytes())
    serialization.load_pem_private_key((root / 'private' / 'ca.key.pem').read_bytes(), None)
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='tcsc_keystore', description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest='cmd', required=True)
    c = sub.add_parser('create', help='create an SROS2 keystore with an enclave per node')
    c.add_argument('dir')
    c.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID the documents allow '
                                                               '(default: $ROS_DOMAIN_ID or 0)')
    c.add_argument('--namespace', default='/', help='namespace the nodes run in (default /)')
    c.add_argument('--nodes', nargs='*', default=None, help=f'subset of {sorted(POLICIES)}')
    c.add_argument('--force', action='store_true', help='replace an existing keystore')
    k = sub.add_parser('auth-key', help='write a random pre-shared key for authenticated messages (0600)')
    k.add_argument('file')
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.cmd == 'auth-key':
        from msg_defs.auth import write_key_file
        try:
            write_key_file(args.file)
        except OSError as exc:
            print(f'tcsc_keystore: error: {args.file}: {exc.strerror or exc}', file=sys.stderr)
            return 2
        print(f'wrote {args.file} (mode 0600); pass it as --auth-key-file / auth_key_file')
        return 0
    domain = args.domain_id if args.domain_id is not None else int(os.environ.get('ROS_DOMAIN_ID', '0'))
    try:
        enclaves = create_keystore(args.dir, domain, args.namespace, args.nodes, args.force)
    except KeystoreError as exc:
        print(f'tcsc_keystore: error: {exc}', file=sys.stderr)
        return 2
    for name, d in enclaves.items():
        print(f'{name}: --ros-args --enclave {ENCLAVE_ROOT}/{name}  ({d})')
    print(f'export ROS_SECURITY_KEYSTORE={Path(args.dir).resolve()} ROS_SECURITY_ENABLE=true '
          f'ROS_SECURITY_STRATEGY=Enforce ROS_DOMAIN_ID={domain}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
