"""SROS2 keystore (tcsc_ros.keystore, ``tcsc_keystore``): layout, OMG schemas, least privilege,
S/MIME signatures, certificates, the enclave argument of every node, and enforcement where the
DDS has security (reported as skipped, with the reason, where it has not)."""
from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tcsc_ros.keystore import ENCLAVE_ROOT, POLICIES, create_keystore, dds_topics, main

ROOT = Path(__file__).resolve().parents[1]
XSD = ROOT / 'test' / 'data' / 'dds_security'
OPENSSL = shutil.which('openssl') or '/usr/bin/openssl'
DOMAIN = int(os.environ.get('ROS_DOMAIN_ID', '87')) % 100 + 5
FILES = ('cert.pem', 'key.pem', 'governance.p7s', 'identity_ca.cert.pem', 'permissions_ca.cert.pem',
         'permissions.p7s')


@pytest.fixture(scope='module')
def keystore(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp('ks') / 'keystore'
    create_keystore(root, domain_id=DOMAIN)
    return root


def _enclave(root: Path, node: str) -> Path:
    return root / 'enclaves' / ENCLAVE_ROOT.lstrip('/') / node


def _topics(perm: Path, kind: str) -> set[str]:
    tree = ET.parse(perm)
    return {t.text for t in tree.getroot().iterfind(f'.//allow_rule/{kind}/topics/topic')}


def test_layout_is_the_sros2_one_and_private_keys_are_owner_only(keystore):
    for node in POLICIES:
        d = _enclave(keystore, node)
        for f in FILES:
            assert (d / f).is_file(), (node, f)
        assert stat.S_IMODE((d / 'key.pem').stat().st_mode) == 0o600
    for f in ('ca.key.pem', 'identity_ca.key.pem', 'permissions_ca.key.pem'):
        assert stat.S_IMODE((keystore / 'private' / f).stat().st_mode) == 0o600
    assert stat.S_IMODE((keystore / 'private').stat().st_mode) == 0o700
    assert (keystore / 'enclaves' / 'governance.p7s').is_file()


def test_documents_validate_against_the_omg_schemas(keystore):
    import xmlschema

    gov_schema = xmlschema.XMLSchema(str(XSD / 'governance.xsd'))
    perm_schema = xmlschema.XMLSchema(str(XSD / 'permissions.xsd'))
    gov_schema.validate(str(keystore / 'enclaves' / 'governance.xml'))
    for node in POLICIES:
        perm_schema.validate(str(_enclave(keystore, node) / 'permissions.xml'))
    # the schemas do catch a broken document
    bad = (keystore / 'enclaves' / 'governance.xml').read_text().replace(
        '<rtps_protection_kind>ENCRYPT', '<rtps_protection_kind>SCRAMBLE')
    assert not gov_schema.is_valid(bad)
    bad = (_enclave(keystore, 'tcsc_recorder') / 'permissions.xml').read_text().replace(
        '<default>DENY</default>', '')
    assert not perm_schema.is_valid(bad)


def test_governance_encrypts_and_admits_no_unauthenticated_participant(keystore):
    rule = ET.parse(keystore / 'enclaves' / 'governance.xml').getroot().find('domain_access_rules/domain_rule')
    assert rule.findtext('domains/id') == str(DOMAIN)
    assert rule.findtext('allow_unauthenticated_participants') == 'false'
    assert rule.findtext('enable_join_access_control') == 'true'
    for k in ('discovery_protection_kind', 'liveliness_protection_kind', 'rtps_protection_kind'):
        assert rule.findtext(k) == 'ENCRYPT'
    topic = rule.find('topic_access_rules/topic_rule')
    assert topic.findtext('data_protection_kind') == 'ENCRYPT'
    assert topic.findtext('enable_read_access_control') == topic.findtext('enable_write_access_control') == 'true'


def test_permissions_are_least_privilege(keystore):
    meas = {'rt/grid/rotor_angles', 'rt/grid/rotor_speeds', 'rt/grid/tcsc_phasors', 'rt/grid/armature_currents'}
    cmd, events, clock = 'rt/tcsc/susceptance_cmd', 'rt/grid/events', 'rt/clock'
    pmu = 'rt/grid/pmu_frames'

    def data(topics: set[str]) -> set[str]:   # what is not node infrastructure
        return {t for t in topics if t.startswith('rt/') and t not in ('rt/rosout', 'rt/parameter_events',
                                                                         'rt/diagnostics')}

    sim = _enclave(keystore, 'tcsc_simulator') / 'permissions.xml'
    assert data(_topics(sim, 'publish')) == meas | {pmu, events, clock}
    assert data(_topics(sim, 'subscribe')) == {cmd}
    for ctrl in ('tcsc_coordinated_controller', 'tcsc_stc_controller'):
        p = _enclave(keystore, ctrl) / 'permissions.xml'
        assert data(_topics(p, 'publish')) == {cmd, events}
        assert data(_topics(p, 'subscribe')) == meas | {clock}
    rec = _enclave(keystore, 'tcsc_recorder') / 'permissions.xml'
    assert data(_topics(rec, 'publish')) == set()                      # the recorder only subscribes
    assert data(_topics(rec, 'subscribe')) == meas | {pmu, cmd, events, clock}
    est = _enclave(keystore, 'tcsc_state_estimator') / 'permissions.xml'
    assert data(_topics(est, 'publish')) == {'rt/est/grid/rotor_angles', 'rt/est/grid/rotor_speeds', events}
    assert data(_topics(est, 'subscribe')) == {pmu, cmd, clock}
    chan = _enclave(keystore, 'tcsc_channel') / 'permissions.xml'
    assert data(_topics(chan, 'publish')) == {'rt/remote/grid/rotor_angles', 'rt/remote/grid/rotor_speeds',
                                              'rt/remote/grid/tcsc_phasors', cmd, events}
    assert data(_topics(chan, 'subscribe')) == (meas - {'rt/grid/armature_currents'}) | {'rt/remote/tcsc/susceptance_cmd'}
    assert 'rt/diagnostics' in _topics(rec, 'subscribe')
    # services: only the node's own parameter services, answered, never called
    assert all(t.startswith('rr/tcsc_simulator/') for t in _topics(sim, 'publish') if t.startswith('rr'))
    assert not any(t.startswith('rq') for t in _topics(sim, 'publish'))
    tree = ET.parse(sim).getroot()
    assert tree.findtext('.//grant/default') == 'DENY' and tree.find('.//deny_rule') is None
    assert tree.findtext('.//grant/subject_name') == f'CN={ENCLAVE_ROOT}/tcsc_simulator'
    pub, _ = dds_topics(POLICIES['tcsc_simulator'], '/area1')
    assert 'rt/area1/grid/rotor_angles' in pub and 'rt/clock' in pub


def test_c37118_enclaves_are_least_privilege(keystore):
    """tcsc_pmu_server reads the PMU topic it serves over TCP and publishes nothing on the bus but
    what every node does; tcsc_pdc_client publishes the PMU topic and reads nothing."""
    infrastructure = {'rt/rosout', 'rt/parameter_events', 'rt/diagnostics', 'ros_discovery_info'}
    for node, publish, subscribe in (('tcsc_pmu_server', set(), {'rt/grid/pmu_frames'}),
                                     ('tcsc_pdc_client', {'rt/grid/pmu_frames'}, set())):
        perm = _enclave(keystore, node) / 'permissions.xml'
        pub, sub = _topics(perm, 'publish'), _topics(perm, 'subscribe')
        services = f'/{node}/'
        assert {t for t in pub if not t.startswith('rr')} == publish | infrastructure, node
        assert {t for t in sub if not t.startswith('rq')} == subscribe | {'ros_discovery_info'}, node
        assert all(services in t and t.endswith('Reply') for t in pub if t.startswith('rr')), node
        assert all(services in t and t.endswith('Request') for t in sub if t.startswith('rq')), node
        assert ET.parse(perm).getroot().findtext('.//grant/default') == 'DENY'
    # neither may command the TCSC, nor publish what the simulator or the estimator publish
    for node in ('tcsc_pmu_server', 'tcsc_pdc_client'):
        pub = _topics(_enclave(keystore, node) / 'permissions.xml', 'publish')
        assert not pub & {'rt/tcsc/susceptance_cmd', 'rt/grid/rotor_angles', 'rt/est/grid/rotor_angles',
                          'rt/grid/events', 'rt/clock'}
    pub, _ = dds_topics(POLICIES['tcsc_pdc_client'], '/area1')
    assert 'rt/area1/grid/pmu_frames' in pub and 'rt/grid/pmu_frames' not in pub


def _smime_verify(signed: Path, ca: Path) -> subprocess.CompletedProcess:
    return subprocess.run([OPENSSL, 'smime', '-verify', '-in', str(signed), '-CAfile', str(ca), '-text'],
                          capture_output=True, timeout=30)


@pytest.mark.skipif(not os.path.exists(OPENSSL), reason='openssl is not installed')
def test_signatures_verify_with_the_ca_and_fail_when_tampered(keystore, tmp_path):
    ca = keystore / 'public' / 'permissions_ca.cert.pem'
    gov = _smime_verify(keystore / 'enclaves' / 'governance.p7s', ca)
    assert gov.returncode == 0, gov.stderr
    assert gov.stdout.replace(b'\r\n', b'\n') == (keystore / 'enclaves' / 'governance.xml').read_bytes()
    for node in POLICIES:
        d = _enclave(keystore, node)
        r = _smime_verify(d / 'permissions.p7s', d / 'permissions_ca.cert.pem')
        assert r.returncode == 0, (node, r.stderr)
        assert r.stdout.replace(b'\r\n', b'\n') == (d / 'permissions.xml').read_bytes()
        cert = subprocess.run([OPENSSL, 'verify', '-CAfile', str(d / 'identity_ca.cert.pem'), str(d / 'cert.pem')],
                              capture_output=True, text=True, timeout=30)
        assert cert.returncode == 0 and 'OK' in cert.stdout, cert.stderr
    tampered = tmp_path / 'permissions.p7s'
    tampered.write_bytes((_enclave(keystore, 'tcsc_recorder') / 'permissions.p7s').read_bytes().replace(
        b'<default>DENY</default>', b'<default>ALLOW</default>'))
    assert _smime_verify(tampered, ca).returncode != 0
    other = tmp_path / 'other'
    create_keystore(other, domain_id=DOMAIN, nodes=['tcsc_recorder'])
    assert _smime_verify(_enclave(keystore, 'tcsc_recorder') / 'permissions.p7s',
                         other / 'public' / 'permissions_ca.cert.pem').returncode != 0


def test_certificates_name_the_enclave_and_are_signed_by_the_ca(keystore):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    ca = x509.load_pem_x509_certificate((keystore / 'public' / 'identity_ca.cert.pem').read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for node in POLICIES:
        cert = x509.load_pem_x509_certificate((_enclave(keystore, node) / 'cert.pem').read_bytes())
        assert cert.subject.rfc4514_string() == f'CN={ENCLAVE_ROOT}/{node}'
        assert cert.issuer == ca.subject
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
        assert isinstance(cert.public_key().curve, ec.SECP256R1)


def test_cli_creates_refuses_to_overwrite_and_writes_auth_keys(tmp_path, capsys):
    assert main(['create', str(tmp_path / 'ks'), '--domain-id', '7', '--nodes', 'tcsc_simulator']) == 0
    assert '--enclave /tcsc_wac/tcsc_simulator' in capsys.readouterr().out
    assert main(['create', str(tmp_path / 'ks')]) == 2
    assert main(['create', str(tmp_path / 'ks'), '--force', '--nodes', 'tcsc_recorder']) == 0
    assert not _enclave(tmp_path / 'ks', 'tcsc_simulator').exists()
    assert main(['create', str(tmp_path / 'x'), '--nodes', 'intruder']) == 2
    assert main(['auth-key', str(tmp_path / 'psk')]) == 0
    assert stat.S_IMODE((tmp_path / 'psk').stat().st_mode) == 0o600
    assert main(['auth-key', str(tmp_path / 'psk')]) == 2     # never overwrites a key


# -- nodes in enclaves ---------------------------------------------------------------------
NODES = [('tcsc_sim.nodes.simulator_node', 'tcsc_simulator'),
         ('tcsc_control.nodes.coordinated_node', 'tcsc_coordinated_controller'),
         ('tcsc_control.nodes.stc_node', 'tcsc_stc_controller'),
         ('tcsc_control.bag.recorder_node', 'tcsc_recorder')]


def _secure_env(keystore: Path) -> dict[str, str]:
    return dict(os.environ, ROS_SECURITY_KEYSTORE=str(keystore), ROS_SECURITY_ENABLE='true',
                ROS_SECURITY_STRATEGY='Enforce', ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


def _probe_security(keystore: Path) -> str | None:
    """None if this DDS can create a secure node in the keystore; else the reason it cannot."""
    code = ('import rclpy\nrclpy.init(args=["--ros-args", "--enclave", "/tcsc_wac/tcsc_recorder"])\n'
            'n = rclpy.create_node("tcsc_recorder"); n.destroy_node(); rclpy.shutdown()\n')
    r = subprocess.run([sys.executable, '-c', code], env=_secure_env(keystore), capture_output=True, text=True,
                       timeout=60)
    if r.returncode == 0:
        return None
    lines = ([line for line in r.stderr.splitlines() if 'security libraries' in line]
             or [line for line in r.stderr.splitlines() if 'security' in line.lower()])
    return (lines[-1] if lines else r.stderr.strip().splitlines()[-1]).strip()


def _enclave_reaches_rcl(keystore: Path, tmp_path: Path, module: str, node: str, params: str) -> None:
    """``--ros-args --enclave`` reaches rcl: an enclave the keystore lacks is refused by name; the
    node's own enclave is found (``Found security directory``)."""
    env = _secure_env(keystore)
    params_file = tmp_path / 'p.yaml'
    params_file.write_text(f'{node}:\n  ros__parameters: {params}\n')
    base = [sys.executable, '-m', module, '--ros-args', '--params-file', str(params_file), '--enclave']
    missing = subprocess.run(base + ['/tcsc_wac/nobody'], env=env, capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2, missing.stdout + missing.stderr
    assert "tcsc_wac/nobody' does not exist" in missing.stderr and 'Traceback' not in missing.stderr
    own = subprocess.Popen(base + [f'{ENCLAVE_ROOT}/{node}'], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    try:
        out = ''
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and own.poll() is None and 'Found security directory' not in out:
            out += own.stdout.readline()
        assert f'Found security directory: {keystore}/enclaves/tcsc_wac/{node}' in out, out
    finally:
        if own.poll() is None:
            own.send_signal(2)
            try:
                own.wait(timeout=10)
            except subprocess.TimeoutExpired:
                own.kill()


@pytest.mark.parametrize('module,node', NODES)
def test_every_node_passes_its_enclave_to_rcl(keystore, tmp_path, module, node):
    """``--ros-args --enclave`` reaches rcl: an enclave the keystore lacks is refused by name; the
    node's own enclave is found (``Found security directory``)."""
    _enclave_reaches_rcl(keystore, tmp_path, module, node,
                         f'\n    output: {tmp_path / "bag"}' if 'recorder' in module else '{}')


@pytest.mark.parametrize('module,node,params', [
    ('tcsc_control.nodes.pmu_server_node', 'tcsc_pmu_server', '{port: 0}'),
    ('tcsc_control.nodes.pdc_client_node', 'tcsc_pdc_client', '{port: 47139, backoff_initial_s: 5.0}')])
def test_c37118_nodes_pass_their_enclave_to_rcl(keystore, tmp_path, module, node, params):
    """The same for the C37.118.2 nodes (the server on an ephemeral port, the client towards a
    port of this suite's range that nothing serves)."""
    _enclave_reaches_rcl(keystore, tmp_path, module, node, params)


def test_sros2_enforcement(keystore, tmp_path):
    """Where the DDS has security: the simulator and its controller run in their enclaves; a
    participant without credentials (the spoofer) never sees a sample, so it cannot answer one,
    and the recorder's enclave may not publish the command. Skipped, with the reason, otherwise."""
    reason = _probe_security(keystore)
    if reason is not None:
        pytest.skip(f'this DDS has no security: {reason}')
    env = _secure_env(keystore)
    out = tmp_path / 'run'
    spoof_env = {k: v for k, v in env.items() if not k.startswith('ROS_SECURITY')}
    spoofer = subprocess.Popen([sys.executable, str(ROOT / 'test' / 'fixtures' / 'spoof_commander.py'),
                                '--report', str(tmp_path / 'spoof.json')], env=spoof_env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert 'ready' in spoofer.stdout.readline()
        run = subprocess.run([sys.executable, '-m', 'tcsc_control.scenario_runner', '--fault-bus', '2',
                              '--fault-cycles', '20', '--duration', '3', '--no-record', '--out', str(out),
                              '--json', '--domain-id', str(DOMAIN), '--keystore', str(keystore)],
                             env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stdout + run.stderr
        summary = json.loads(run.stdout)
        assert summary['stable'] and summary['missed'] == 0 and summary['intrusions'] == 0
    finally:
        spoofer.send_signal(2)
        spoofer.wait(timeout=10)
    assert json.loads((tmp_path / 'spoof.json').read_text())['commands'] == 0
    code = ('import rclpy\nfrom std_msgs.msg import Float64MultiArray\n'
            'rclpy.init(args=["--ros-args", "--enclave", "/tcsc_wac/tcsc_recorder"])\n'
            'n = rclpy.create_node("tcsc_recorder")\n'
            'n.create_publisher(Float64MultiArray, "tcsc/susceptance_cmd", 10)\n')
    denied = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, timeout=60)
    assert denied.returncode != 0, 'the recorder enclave could create a command publisher'
