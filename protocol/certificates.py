"""X.509 material for ``cslam certs``: an EC P-256 CA and CA-signed node certificates, as PEM.

``ca_certificate`` makes a self-signed CA (basic constraints ca=True, path length 0);
``node_certificate`` a leaf for one node whose common name is the node name (the ACL's
subject), usable as TLS server and client (mutual TLS), with the given subject alternative
names (IP addresses or DNS names). Validity: 5 minutes back to ``VALID_DAYS`` ahead.
Uses the ``cryptography`` package, imported inside the functions (``cslam certs`` alone
needs it: ~0.1-0.4 s to import; a secured session loads this module but never signs).
"""
from __future__ import annotations

import datetime
import ipaddress

VALID_DAYS = 3650


def new_key():
    """A new EC private key on SECP256R1."""
    from cryptography.hazmat.primitives.asymmetric import ec  # lazy: cryptography, `cslam certs` only

    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str, swarm: str | None = None):
    from cryptography import x509  # lazy: cryptography, `cslam certs` only
    from cryptography.x509.oid import NameOID  # lazy: cryptography, `cslam certs` only

    attrs = [x509.NameAttribute(NameOID.COMMON_NAME, common_name)]
    if swarm is not None:
        attrs.append(x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"cslam swarm {swarm}"))
    return x509.Name(attrs)


def _validity(builder):
    now = datetime.datetime.now(datetime.timezone.utc)
    return builder.not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(
        now + datetime.timedelta(days=VALID_DAYS))


def ca_certificate(key, swarm: str):
    """Self-signed CA certificate of ``swarm`` for private key ``key``."""
    from cryptography import x509  # lazy: cryptography, `cslam certs` only
    from cryptography.hazmat.primitives import hashes  # lazy: cryptography, `cslam certs` only

    name = _name(f"cslam-{swarm}-ca", swarm)
    builder = _validity(x509.CertificateBuilder().subject_name(name).issuer_name(name)
                        .public_key(key.public_key()).serial_number(x509.random_serial_number()))
    builder = (builder.add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                            content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False,
                                            encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False))
    return builder.sign(key, hashes.SHA256())


def node_certificate(key, node: str, sans: list[str], ca_key, ca_cert):
    """Certificate of ``node`` (common name) for ``key``, signed by the CA, with ``sans``."""
    from cryptography import x509  # lazy: cryptography, `cslam certs` only
    from cryptography.hazmat.primitives import hashes  # lazy: cryptography, `cslam certs` only
    from cryptography.x509.oid import ExtendedKeyUsageOID  # lazy: cryptography, `cslam certs` only

    alt = []
    for host in sans:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            alt.append(x509.DNSName(host))
    builder = _validity(x509.CertificateBuilder().subject_name(_name(node)).issuer_name(ca_cert.subject)
                        .public_key(key.public_key()).serial_number(x509.random_serial_number()))
    builder = (builder.add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                            content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False,
                                            encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                     ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
               .add_extension(x509.SubjectAlternativeName(alt), critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                              critical=False))
    return builder.sign(ca_key, hashes.SHA256())


def key_pem(key) -> bytes:
    """Unencrypted PKCS#8 PEM of a private key."""
    from cryptography.hazmat.primitives import serialization  # lazy: cryptography, `cslam certs` only

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def cert_pem(cert) -> bytes:
    """PEM of a certificate."""
    from cryptography.hazmat.primitives import serialization  # lazy: cryptography, `cslam certs` only

    return cert.public_bytes(serialization.Encoding.PEM)
