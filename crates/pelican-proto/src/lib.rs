//! Generated code of the pelican gRPC API v1 (`proto/pelican/v1/`).
//!
//! Module map:
//! - [`v1`]: messages, clients (`*_client`) and servers (`*_server`) of package `pelican.v1`.
//! - [`FILE_DESCRIPTOR_SET`]: the encoded descriptor set, served by gRPC reflection.

/// Package `pelican.v1`.
#[allow(clippy::all, missing_docs)]
pub mod v1 {
    tonic::include_proto!("pelican.v1");
}

/// Encoded `google.protobuf.FileDescriptorSet` of every file in `proto/pelican/v1/`.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/pelican_descriptor.bin"));

#[cfg(test)]
mod tests {
    use prost::Message;

    #[test]
    fn descriptor_set_lists_every_service() {
        let set = prost_types_shim::decode(super::FILE_DESCRIPTOR_SET);
        for service in [
            "Embodiments",
            "Rollouts",
            "Evaluator",
            "Selection",
            "Evaluation",
            "Imagination",
        ] {
            assert!(set.contains(&service.to_string()), "missing {service}");
        }
    }

    #[test]
    fn messages_round_trip() {
        let request = super::v1::RankPoliciesRequest {
            policies: vec![super::v1::PolicyOutcomes {
                name: "a".into(),
                estimated_success_rate: 0.25,
                ..Default::default()
            }],
            bootstrap: None,
        };
        let bytes = request.encode_to_vec();
        let decoded = super::v1::RankPoliciesRequest::decode(bytes.as_slice()).unwrap();
        assert_eq!(decoded, request);
    }

    /// Minimal reader of service names from a FileDescriptorSet, so the test needs no
    /// prost-types dependency.
    mod prost_types_shim {
        use prost::Message;

        #[derive(Clone, PartialEq, Message)]
        struct Set {
            #[prost(message, repeated, tag = "1")]
            file: Vec<File>,
        }
        #[derive(Clone, PartialEq, Message)]
        struct File {
            #[prost(message, repeated, tag = "6")]
            service: Vec<Service>,
        }
        #[derive(Clone, PartialEq, Message)]
        struct Service {
            #[prost(string, tag = "1")]
            name: String,
        }

        pub fn decode(bytes: &[u8]) -> Vec<String> {
            Set::decode(bytes)
                .expect("descriptor set decodes")
                .file
                .into_iter()
                .flat_map(|f| f.service.into_iter().map(|s| s.name))
                .collect()
        }
    }
}
