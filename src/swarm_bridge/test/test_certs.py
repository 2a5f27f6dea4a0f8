"""make_certs: the CA and site certificates, and the TLS contexts they make."""

from __future__ import annotations

import ssl

from cryptography import x509
import pytest
from swarm_bridge.certs import (certificate_sites, client_context, main, make_certs,
                                server_context, TlsFiles)
from swarm_bridge.errors import CertificateError


def test_site_certificate_names_the_site(certs):
    cert = x509.load_pem_x509_certificate(open(certs['ucla'].cert, 'rb').read())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ['ucla']
    assert isinstance(server_context(certs['ucla']), ssl.SSLContext)
    context = client_context(certs['uc'])
    assert context.check_hostname and context.verify_mode == ssl.CERT_REQUIRED


def test_adding_a_site_reuses_the_ca(tmp_path):
    first = make_certs(tmp_path, ['ucla'])
    ca_before = open(first['ucla'].ca, 'rb').read()
    make_certs(tmp_path, ['uc'])
    assert open(first['ucla'].ca, 'rb').read() == ca_before
    assert (tmp_path / 'ca.key').stat().st_mode & 0o077 == 0


@pytest.mark.parametrize('site', ['UCLA', '1lab', 'a.b', ''])
def test_bad_site_names_are_refused(tmp_path, site):
    with pytest.raises(CertificateError, match='must match'):
        make_certs(tmp_path, [site])


def test_missing_files_are_named(tmp_path):
    files = TlsFiles(ca=str(tmp_path / 'ca.pem'), cert='x', key='y')
    with pytest.raises(CertificateError, match='tls.ca .*ca.pem'):
        files.check()


def test_key_that_does_not_match_is_refused(certs):
    mixed = TlsFiles(ca=certs['ucla'].ca, cert=certs['ucla'].cert, key=certs['uc'].key)
    with pytest.raises(CertificateError, match='cannot load certificate'):
        server_context(mixed)


def test_certificate_sites():
    cert = {'subject': ((('commonName', 'uc'),),),
            'subjectAltName': (('DNS', 'uc'), ('IP Address', '1.2.3.4'))}
    assert certificate_sites(cert) == {'uc'}
    assert certificate_sites(None) == set()


def test_command_line(tmp_path, capsys):
    assert main(['--out', str(tmp_path), 'ucla', 'uc']) == 0
    assert 'tls.cert=' in capsys.readouterr().out
    assert (tmp_path / 'uc.key').exists()
    assert main(['--out', str(tmp_path), 'Bad']) == 1
    assert 'must match' in capsys.readouterr().err
