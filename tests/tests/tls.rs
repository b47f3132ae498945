//! End-to-end TLS and mutual TLS: a CA, a server certificate for `localhost` and a client
//! certificate are made at test time; calls over TLS succeed, plain-text clients are refused,
//! and with a client CA only clients presenting a certificate it signed get through.

use std::time::Duration;

use pelican_proto::v1;
use pelican_proto::v1::evaluation_client::EvaluationClient;
use pelican_server::ServerConfig;
use pelican_server::tls::TlsConfig;
use pelican_tests::TestServer;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

/// PEM text of a test PKI.
struct Pki {
    ca_cert: String,
    server_cert: String,
    server_key: String,
    client_cert: String,
    client_key: String,
    /// A client certificate signed by a CA the server does not trust.
    stranger_cert: String,
    stranger_key: String,
}

fn ca(name: &str) -> (String, Issuer<'static, KeyPair>) {
    let key = KeyPair::generate().unwrap();
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.distinguished_name.push(DnType::CommonName, name);
    params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let cert = params.self_signed(&key).unwrap();
    (cert.pem(), Issuer::new(params, key))
}

fn leaf(
    issuer: &Issuer<'static, KeyPair>,
    names: &[&str],
    usage: ExtendedKeyUsagePurpose,
) -> (String, String) {
    let key = KeyPair::generate().unwrap();
    let mut params =
        CertificateParams::new(names.iter().map(|n| n.to_string()).collect::<Vec<_>>()).unwrap();
    params.distinguished_name.push(DnType::CommonName, names[0]);
    params.extended_key_usages = vec![usage];
    let cert = params.signed_by(&key, issuer).unwrap();
    (cert.pem(), key.serialize_pem())
}

fn pki() -> Pki {
    let (ca_cert, issuer) = ca("pelican test CA");
    let (server_cert, server_key) = leaf(
        &issuer,
        &["localhost", "127.0.0.1"],
        ExtendedKeyUsagePurpose::ServerAuth,
    );
    let (client_cert, client_key) = leaf(
        &issuer,
        &["policy-runner"],
        ExtendedKeyUsagePurpose::ClientAuth,
    );
    let (_, stranger_issuer) = ca("someone else's CA");
    let (stranger_cert, stranger_key) = leaf(
        &stranger_issuer,
        &["stranger"],
        ExtendedKeyUsagePurpose::ClientAuth,
    );
    Pki {
        ca_cert,
        server_cert,
        server_key,
        client_cert,
        client_key,
        stranger_cert,
        stranger_key,
    }
}

async fn start(pki: &Pki, mutual: bool) -> TestServer {
    let tls = TlsConfig::from_pem(
        pki.server_cert.clone(),
        pki.server_key.clone(),
        mutual.then(|| pki.ca_cert.clone().into_bytes()),
    )
    .expect("a valid TLS setup");
    TestServer::start(ServerConfig {
        tls: Some(tls),
        ..ServerConfig::default()
    })
    .await
}

/// A TLS channel to `localhost` on the server's port that trusts the test CA, presenting
/// `identity` when given.
async fn tls_channel(
    server: &TestServer,
    pki: &Pki,
    identity: Option<(&str, &str)>,
) -> Result<Channel, tonic::transport::Error> {
    let mut tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(&pki.ca_cert))
        .domain_name("localhost");
    if let Some((cert, key)) = identity {
        tls = tls.identity(Identity::from_pem(cert, key));
    }
    Channel::from_shared(format!("https://localhost:{}", server.addr.port()))
        .unwrap()
        .tls_config(tls)?
        .connect_timeout(Duration::from_secs(5))
        .timeout(Duration::from_secs(10))
        .connect()
        .await
}

fn request() -> v1::RankPoliciesRequest {
    let policy = |name: &str, estimated: f64, reference: f64| v1::PolicyOutcomes {
        name: name.into(),
        estimated_success_rate: estimated,
        reference_success_rate: reference,
        ..Default::default()
    };
    v1::RankPoliciesRequest {
        policies: vec![
            policy("a", 0.2, 0.3),
            policy("b", 0.5, 0.4),
            policy("c", 0.9, 0.8),
        ],
        bootstrap: None,
    }
}

/// One RankPolicies call over `channel`, or the error the client saw (connect or call).
async fn call(channel: Result<Channel, tonic::transport::Error>) -> Result<usize, String> {
    let channel = channel.map_err(|e| format!("connect: {e:?}"))?;
    EvaluationClient::new(channel)
        .rank_policies(request())
        .await
        .map(|r| r.into_inner().policies.len())
        .map_err(|s| format!("call: {s:?}"))
}

async fn plain_text_call(server: &TestServer) -> Result<usize, String> {
    let channel = Channel::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect_timeout(Duration::from_secs(5))
        .timeout(Duration::from_secs(10))
        .connect()
        .await;
    call(channel).await
}

#[tokio::test]
async fn tls_calls_succeed_and_plain_text_is_refused() {
    let pki = pki();
    let server = start(&pki, false).await;
    assert_eq!(call(tls_channel(&server, &pki, None).await).await, Ok(3));
    let refused = plain_text_call(&server).await;
    assert!(
        refused.is_err(),
        "a plain-text client got through: {refused:?}"
    );
    // A client that does not trust the server's CA refuses the server.
    let untrusting = Channel::from_shared(format!("https://localhost:{}", server.addr.port()))
        .unwrap()
        .tls_config(
            ClientTlsConfig::new()
                .ca_certificate(Certificate::from_pem(&pki.stranger_cert))
                .domain_name("localhost"),
        )
        .unwrap()
        .connect_timeout(Duration::from_secs(5))
        .connect()
        .await;
    assert!(call(untrusting).await.is_err());
    // The server is still healthy after the refused handshakes.
    assert_eq!(call(tls_channel(&server, &pki, None).await).await, Ok(3));
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn mutual_tls_needs_a_client_certificate_of_the_ca() {
    let pki = pki();
    let server = start(&pki, true).await;
    let anonymous = call(tls_channel(&server, &pki, None).await).await;
    assert!(
        anonymous.is_err(),
        "a client without a certificate got through: {anonymous:?}"
    );
    let stranger =
        call(tls_channel(&server, &pki, Some((&pki.stranger_cert, &pki.stranger_key))).await).await;
    assert!(
        stranger.is_err(),
        "a client certificate of another CA got through: {stranger:?}"
    );
    assert!(plain_text_call(&server).await.is_err());
    let accepted =
        call(tls_channel(&server, &pki, Some((&pki.client_cert, &pki.client_key))).await).await;
    assert_eq!(accepted, Ok(3));
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn bad_pem_is_refused_before_serving() {
    let pki = pki();
    let err =
        TlsConfig::from_pem(pki.server_key.clone(), pki.server_cert.clone(), None).unwrap_err();
    assert!(err.to_string().contains("<certificate chain>"), "{err}");
    let err =
        TlsConfig::from_pem(pki.server_cert.clone(), pki.client_key.clone(), None).unwrap_err();
    assert!(err.to_string().contains("cannot be set up"), "{err}");
}
