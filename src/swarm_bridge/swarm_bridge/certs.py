"""A small certificate authority for the bridge, and the TLS contexts built from it.

Pure module (no rclpy). ``make_certs`` writes ``ca.pem`` / ``ca.key`` and, per site,
``<site>.pem`` / ``<site>.key``: EC P-256 keys, certificates whose common name and only
DNS subject-alternative name are the site name, usable for both TLS client and server
authentication. A bridge proves its site by its certificate: clients check the server's
name against the peer they dialled, servers check the client's against its hello and the
allowed peers.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
import datetime
import os
import pathlib
import re
import ssl
import sys
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from swarm_bridge.errors import CertificateError

SITE_NAME = re.compile(r'^[a-z][a-z0-9_]{0,31}$')


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of one bridge: the CA that signs every site, and this site's cert and key."""

    ca: str
    cert: str
    key: str

    def check(self) -> None:
        """Raise CertificateError naming the first file that is missing or unreadable."""
        for field in ('ca', 'cert', 'key'):
            path = getattr(self, field)
            if not path:
                raise CertificateError(f'tls.{field} is empty')
            if not os.access(path, os.R_OK):
                raise CertificateError(f'tls.{field} {path!r} does not exist or is unreadable')


def _write(path: pathlib.Path, data: bytes, private: bool) -> None:
    path.write_bytes(data)
    if private:
        path.chmod(0o600)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def make_certs(out_dir: str | os.PathLike[str], sites: Sequence[str], days: int = 365,
               ca_name: str = 'swarmnet CA') -> dict[str, TlsFiles]:
    """Create a CA and one certificate per site in ``out_dir``; return each site's files.

    An existing CA in ``out_dir`` is reused, so sites can be added later.
    """
    if not sites:
        raise CertificateError('no site given')
    for site in sites:
        if not SITE_NAME.match(site):
            raise CertificateError(
                f'site name {site!r} must match {SITE_NAME.pattern} (it becomes a DNS name)')
    if days < 1:
        raise CertificateError(f'days must be >= 1, got {days}')
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ca_cert_path, ca_key_path = out / 'ca.pem', out / 'ca.key'
    now = datetime.datetime.now(datetime.timezone.utc)
    start = now - datetime.timedelta(minutes=5)  # Tolerate peers whose clocks run a bit late.
    end = now + datetime.timedelta(days=days)
    if ca_cert_path.exists() and ca_key_path.exists():
        ca_cert = x509.load_pem_x509_certificate(ca_cert_path.read_bytes())
        loaded = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
        if not isinstance(loaded, ec.EllipticCurvePrivateKey):
            raise CertificateError(f'{ca_key_path} is not an EC private key')
        ca_key = loaded
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ca_name)])
        ca_cert = (
            x509.CertificateBuilder().subject_name(ca_subject).issuer_name(ca_subject)
            .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(
                digital_signature=True, key_cert_sign=True, crl_sign=True,
                content_commitment=False, key_encipherment=False, data_encipherment=False,
                key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
        _write(ca_key_path, _key_pem(ca_key), private=True)
        _write(ca_cert_path, ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
    files: dict[str, TlsFiles] = {}
    for site in sites:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, site)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName([x509.DNSName(site)]), critical=False)
            .add_extension(x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
        cert_path, key_path = out / f'{site}.pem', out / f'{site}.key'
        _write(key_path, _key_pem(key), private=True)
        _write(cert_path, cert.public_bytes(serialization.Encoding.PEM), private=False)
        files[site] = TlsFiles(ca=str(ca_cert_path), cert=str(cert_path), key=str(key_path))
    return files


def _context(purpose: ssl.Purpose, files: TlsFiles) -> ssl.SSLContext:
    files.check()
    try:
        context = ssl.create_default_context(purpose, cafile=files.ca)
    except (ssl.SSLError, OSError) as error:
        raise CertificateError(f'tls.ca {files.ca!r} is not a CA certificate: {error}') from None
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    context.verify_mode = ssl.CERT_REQUIRED
    try:
        context.load_cert_chain(files.cert, files.key)
    except (ssl.SSLError, ValueError) as error:
        raise CertificateError(
            f'cannot load certificate {files.cert} with key {files.key}: {error}') from None
    return context


def server_context(files: TlsFiles) -> ssl.SSLContext:
    """TLS context for accepted connections: the client must present a cert of our CA."""
    return _context(ssl.Purpose.CLIENT_AUTH, files)


def client_context(files: TlsFiles) -> ssl.SSLContext:
    """TLS context for dialled connections: the server's cert must name the dialled site."""
    context = _context(ssl.Purpose.SERVER_AUTH, files)
    context.check_hostname = True
    return context


def certificate_sites(peer_cert: dict[str, Any] | None) -> set[str]:
    """Site names a verified peer certificate (``SSLObject.getpeercert()``) vouches for."""
    if not peer_cert:
        return set()
    names = {value for kind, value in peer_cert.get('subjectAltName', ()) if kind == 'DNS'}
    for rdn in peer_cert.get('subject', ()):
        names.update(value for key, value in rdn if key == 'commonName')
    return names


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``make_certs --out DIR SITE [SITE ...]``."""
    parser = argparse.ArgumentParser(
        prog='make_certs', description='Make a small CA and one TLS certificate per site.')
    parser.add_argument('sites', nargs='+', help='site names, e.g. ucla uc')
    parser.add_argument('--out', required=True, help='directory for the PEM files')
    parser.add_argument('--days', type=int, default=365, help='validity, days (365)')
    args = parser.parse_args(argv)
    try:
        files = make_certs(args.out, args.sites, days=args.days)
    except (CertificateError, OSError) as error:
        print(f'make_certs: {error}', file=sys.stderr)
        return 1
    for site, site_files in files.items():
        print(f'{site}: tls.ca={site_files.ca} tls.cert={site_files.cert} '
              f'tls.key={site_files.key}')
    print("Copy ca.pem and each site's .pem/.key to that site; keep ca.key offline.")
    return 0


if __name__ == '__main__':
    sys.exit(main())
