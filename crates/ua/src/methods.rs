//! The cell's node manager: an in-memory node manager holding the model,
//! whose `Call` service turns the `Cell` methods into hub commands.
//!
//! `LoadJob(Program, PanelSerial)` goes to [`control::Hub::request_job`]
//! the same way.
//!
//! Every call goes through [`control::Hub::command`] with the session's real
//! identity, so that refusals are audited like acceptances: the user's own
//! role over a SignAndEncrypt session, the Viewer role otherwise (anonymous
//! sessions, Sign-only and unsecured channels). Owns no state of the cell.

use std::collections::HashMap;
use std::sync::Arc;

use async_trait::async_trait;
use control::{Command, Hub, Identity, JobRefusal, JobRequest, PanelSerial, Refusal, Role, Users};
use opcua::server::address_space::{AddressSpace, add_namespaces};
use opcua::server::diagnostics::NamespaceMetadata;
use opcua::server::node_manager::memory::{InMemoryNodeManager, InMemoryNodeManagerImpl};
use opcua::server::node_manager::{MethodCall, RequestContext, ServerContext};
use opcua::sync::RwLock;
use opcua::types::{
    DiagnosticBits, DiagnosticInfo, MessageSecurityMode, NodeId, StatusCode, UAString, Variant,
};

use crate::auth::identity_of;
use crate::model;

/// The interface name the hub's audit trail records for OPC UA commands.
pub const CHANNEL: &str = "opcua";

/// The node manager type the server holds.
pub type CellNodeManager = InMemoryNodeManager<CellNodes>;

/// The cell's part of the address space.
pub struct CellNodes {
    namespace_index: u16,
    hub: Hub,
    users: Arc<Users>,
    methods: HashMap<NodeId, Command>,
    load_job: NodeId,
}

impl CellNodes {
    /// Registers the namespace and builds the model with the hub's current
    /// snapshot (called by the server builder).
    pub fn build(
        context: &ServerContext,
        space: &mut AddressSpace,
        hub: Hub,
        users: Arc<Users>,
    ) -> CellNodes {
        let ns = add_namespaces(context, space, &[model::NAMESPACE_URI])
            .first()
            .copied()
            .unwrap_or_default();
        model::build(space, ns, &hub.snapshot());
        let methods = model::METHODS
            .iter()
            .map(|(name, command)| (NodeId::new(ns, model::method_id(name)), *command))
            .collect();
        CellNodes {
            namespace_index: ns,
            hub,
            users,
            methods,
            load_job: NodeId::new(ns, model::method_id(model::LOAD_JOB)),
        }
    }

    /// `Cell.LoadJob(Program, PanelSerial)`: the job handed to the hub's
    /// loader with the session's identity; its answer as the output, or
    /// the refusal's status (with its text when the client asks for
    /// diagnostics).
    async fn load_job(&self, call: &mut MethodCall, who: &Identity) {
        let args: Vec<Option<String>> = call
            .arguments()
            .iter()
            .map(|v| match v {
                Variant::String(s) => Some(s.as_ref().to_string()),
                _ => None,
            })
            .collect();
        let (program, serial) = match args.as_slice() {
            [Some(p), Some(s)] => (p.clone(), s.clone()),
            [_, _] => {
                call.set_status(StatusCode::BadTypeMismatch);
                return;
            }
            [] | [_] => {
                call.set_status(StatusCode::BadArgumentsMissing);
                return;
            }
            _ => {
                call.set_status(StatusCode::BadTooManyArguments);
                return;
            }
        };
        let result = match PanelSerial::parse(&serial) {
            Err(e) => Err((StatusCode::BadInvalidArgument, e.to_string())),
            Ok(panel_serial) => self
                .hub
                .request_job(
                    JobRequest {
                        program,
                        panel_serial,
                    },
                    who,
                )
                .await
                .map_err(|r| (job_refusal_status(&r), r.to_string())),
        };
        match result {
            Ok(line) => {
                call.set_outputs(vec![Variant::String(UAString::from(line))]);
                call.set_status(StatusCode::Good);
            }
            Err((code, text)) => {
                call.set_status(code);
                if call
                    .diagnostic_bits()
                    .contains(DiagnosticBits::OPERATIONAL_LEVEL_ADDITIONAL_INFO)
                {
                    call.set_diagnostic_info(DiagnosticInfo {
                        additional_info: Some(UAString::from(text)),
                        ..Default::default()
                    });
                }
            }
        }
    }

    /// The index of the cell's namespace on this server.
    pub fn namespace_index(&self) -> u16 {
        self.namespace_index
    }

    /// The identity a session's commands carry.
    fn identity(&self, context: &RequestContext) -> Identity {
        let mode = context.session().read().message_security_mode();
        let (user, role) = identity_of(context.user_token(), &self.users);
        let role = if mode == MessageSecurityMode::SignAndEncrypt {
            role
        } else {
            Role::Viewer
        };
        Identity {
            user,
            role,
            channel: CHANNEL.to_string(),
        }
    }
}

/// The status code a job's refusal maps to.
pub fn job_refusal_status(refusal: &JobRefusal) -> StatusCode {
    match refusal {
        JobRefusal::NotOperator { .. } => StatusCode::BadUserAccessDenied,
        JobRefusal::UnknownProgram { .. } => StatusCode::BadInvalidArgument,
        JobRefusal::NotOffered => StatusCode::BadNotSupported,
        JobRefusal::NotNow { .. } | JobRefusal::NotLoaded { .. } | JobRefusal::Busy => {
            StatusCode::BadInvalidState
        }
    }
}

/// The status code a refusal maps to.
pub fn refusal_status(refusal: &Refusal) -> StatusCode {
    match refusal {
        Refusal::NotOperator { .. } => StatusCode::BadUserAccessDenied,
        Refusal::NotNow { .. } | Refusal::NotReady { .. } | Refusal::NoJob { .. } => {
            StatusCode::BadInvalidState
        }
    }
}

#[async_trait]
impl InMemoryNodeManagerImpl for CellNodes {
    async fn init(&self, _space: &mut AddressSpace, _context: ServerContext) {}

    fn name(&self) -> &str {
        "tandem-cell"
    }

    fn namespaces(&self) -> Vec<NamespaceMetadata> {
        vec![NamespaceMetadata {
            is_namespace_subset: Some(false),
            namespace_uri: model::NAMESPACE_URI.to_string(),
            namespace_index: self.namespace_index,
            ..Default::default()
        }]
    }

    async fn call(
        &self,
        context: &RequestContext,
        _space: &RwLock<AddressSpace>,
        methods_to_call: &mut [&mut &mut MethodCall],
    ) -> Result<(), StatusCode> {
        let who = self.identity(context);
        for call in methods_to_call {
            if *call.method_id() == self.load_job {
                self.load_job(call, &who).await;
                continue;
            }
            let Some(command) = self.methods.get(call.method_id()).copied() else {
                call.set_status(StatusCode::BadMethodInvalid);
                continue;
            };
            match self.hub.command(command, &who) {
                Ok(state) => {
                    call.set_outputs(vec![Variant::String(UAString::from(state.as_str()))]);
                    call.set_status(StatusCode::Good);
                }
                Err(refusal) => {
                    call.set_status(refusal_status(&refusal));
                    if call
                        .diagnostic_bits()
                        .contains(DiagnosticBits::OPERATIONAL_LEVEL_ADDITIONAL_INFO)
                    {
                        call.set_diagnostic_info(DiagnosticInfo {
                            additional_info: Some(UAString::from(refusal.to_string())),
                            ..Default::default()
                        });
                    }
                }
            }
        }
        Ok(())
    }
}
