//! Who may open a session: the user tokens each endpoint offers and the
//! check of user names and passwords against [`control::Users`].
//!
//! Owns session activation only. What a session may then do (read and browse
//! for everyone, the `Cell` methods for operators over SignAndEncrypt) is
//! decided per call in the `methods` module.

use std::sync::Arc;

use async_trait::async_trait;
use control::{Role, Users};
use opcua::crypto::SecurityPolicy;
use opcua::server::ServerEndpoint;
use opcua::server::authenticator::{
    AuthManager, Password, UserToken, user_pass_security_policy_id,
};
use opcua::types::{Error, StatusCode, UAString, UserTokenPolicy, UserTokenType};

/// The policy id of the anonymous token (as async-opcua expects it).
const POLICY_ID_ANONYMOUS: &str = "anonymous";

/// The prefix of a logged-in user's token: `user:NAME`.
const USER_PREFIX: &str = "user:";

/// The session's user: who and with what role, from its token.
pub fn identity_of(token: &UserToken, users: &Users) -> (String, Role) {
    if token.is_anonymous() {
        return (String::new(), Role::Viewer);
    }
    match token.0.strip_prefix(USER_PREFIX) {
        Some(name) => {
            let role = users
                .users()
                .iter()
                .find(|u| u.name == name)
                .map(|u| u.role)
                .unwrap_or(Role::Viewer);
            (name.to_string(), role)
        }
        None => (token.0.clone(), Role::Viewer),
    }
}

/// The authenticator: anonymous sessions when the configuration allows
/// them, user names and passwords from the users file on secured endpoints.
pub struct Authenticator {
    users: Arc<Users>,
    anonymous: bool,
}

impl Authenticator {
    /// An authenticator over `users`; `anonymous` allows anonymous sessions.
    pub fn new(users: Arc<Users>, anonymous: bool) -> Authenticator {
        Authenticator { users, anonymous }
    }
}

fn is_secured(endpoint: &ServerEndpoint) -> bool {
    !matches!(
        endpoint.security_policy(),
        SecurityPolicy::None | SecurityPolicy::Unknown
    )
}

#[async_trait]
impl AuthManager for Authenticator {
    async fn authenticate_anonymous_token(&self, _endpoint: &ServerEndpoint) -> Result<(), Error> {
        if self.anonymous {
            Ok(())
        } else {
            Err(Error::new(
                StatusCode::BadIdentityTokenRejected,
                "anonymous sessions are not allowed on this server",
            ))
        }
    }

    async fn authenticate_username_identity_token(
        &self,
        endpoint: &ServerEndpoint,
        username: &str,
        password: &Password,
    ) -> Result<UserToken, Error> {
        if !is_secured(endpoint) {
            return Err(Error::new(
                StatusCode::BadIdentityTokenRejected,
                "user names are accepted on the Basic256Sha256 endpoints only",
            ));
        }
        // Argon2 takes tens of milliseconds: keep it off the runtime's workers.
        let users = self.users.clone();
        let name = username.to_string();
        let password = password.get().to_string();
        let role = tokio::task::spawn_blocking(move || users.verify(&name, &password))
            .await
            .map_err(|e| Error::new(StatusCode::BadInternalError, e.to_string()))?;
        match role {
            Some(_) => Ok(UserToken(format!("{USER_PREFIX}{username}"))),
            None => Err(Error::new(
                StatusCode::BadIdentityTokenRejected,
                format!("user \"{username}\": wrong user name or password"),
            )),
        }
    }

    fn user_token_policies(&self, endpoint: &ServerEndpoint) -> Vec<UserTokenPolicy> {
        let mut policies = Vec::with_capacity(2);
        if self.anonymous {
            policies.push(UserTokenPolicy {
                policy_id: UAString::from(POLICY_ID_ANONYMOUS),
                token_type: UserTokenType::Anonymous,
                issued_token_type: UAString::null(),
                issuer_endpoint_url: UAString::null(),
                security_policy_uri: UAString::null(),
            });
        }
        if is_secured(endpoint) {
            policies.push(UserTokenPolicy {
                policy_id: user_pass_security_policy_id(endpoint),
                token_type: UserTokenType::UserName,
                issued_token_type: UAString::null(),
                issuer_endpoint_url: UAString::null(),
                security_policy_uri: UAString::null(),
            });
        }
        policies
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use opcua::types::MessageSecurityMode;

    fn users() -> Arc<Users> {
        let mut u = Users::default();
        u.set("ana", Role::Operator, "correct horse").unwrap();
        u.set("vic", Role::Viewer, "battery staple").unwrap();
        Arc::new(u)
    }

    fn endpoint(policy: SecurityPolicy, mode: MessageSecurityMode) -> ServerEndpoint {
        ServerEndpoint::new("/", policy, mode, &[])
    }

    #[tokio::test]
    async fn passwords_are_checked_and_tokens_name_the_user() {
        let a = Authenticator::new(users(), false);
        let e = endpoint(
            SecurityPolicy::Basic256Sha256,
            MessageSecurityMode::SignAndEncrypt,
        );
        let t = a
            .authenticate_username_identity_token(&e, "ana", &Password::new("correct horse".into()))
            .await
            .unwrap();
        assert_eq!(
            identity_of(&t, &users()),
            ("ana".to_string(), Role::Operator)
        );
        let wrong = a
            .authenticate_username_identity_token(
                &e,
                "ana",
                &Password::new("battery staple".into()),
            )
            .await;
        assert_eq!(
            wrong.unwrap_err().status(),
            StatusCode::BadIdentityTokenRejected
        );
        let none = endpoint(SecurityPolicy::None, MessageSecurityMode::None);
        let plain = a
            .authenticate_username_identity_token(
                &none,
                "ana",
                &Password::new("correct horse".into()),
            )
            .await;
        assert!(plain.is_err(), "no passwords over an unsecured endpoint");
        assert!(a.authenticate_anonymous_token(&none).await.is_err());
    }

    #[test]
    fn token_policies_follow_the_configuration() {
        let none = endpoint(SecurityPolicy::None, MessageSecurityMode::None);
        let sign = endpoint(SecurityPolicy::Basic256Sha256, MessageSecurityMode::Sign);
        let types = |a: &Authenticator, e: &ServerEndpoint| -> Vec<UserTokenType> {
            a.user_token_policies(e)
                .into_iter()
                .map(|p| p.token_type)
                .collect()
        };
        let closed = Authenticator::new(users(), false);
        assert!(types(&closed, &none).is_empty());
        assert_eq!(types(&closed, &sign), vec![UserTokenType::UserName]);
        let open = Authenticator::new(users(), true);
        assert_eq!(types(&open, &none), vec![UserTokenType::Anonymous]);
        assert_eq!(
            types(&open, &sign),
            vec![UserTokenType::Anonymous, UserTokenType::UserName]
        );
    }

    #[test]
    fn unknown_and_anonymous_tokens_are_viewers() {
        let u = users();
        let anonymous = UserToken("ANONYMOUS".into());
        assert_eq!(identity_of(&anonymous, &u), (String::new(), Role::Viewer));
        let gone = UserToken("user:bob".into());
        assert_eq!(identity_of(&gone, &u), ("bob".to_string(), Role::Viewer));
        let vic = UserToken("user:vic".into());
        assert_eq!(identity_of(&vic, &u), ("vic".to_string(), Role::Viewer));
    }
}
